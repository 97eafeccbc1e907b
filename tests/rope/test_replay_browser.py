"""Replays in a real browser: a recorded online episode, rendered by headless Chromium.

The run is tiny (a stand-in model trained on the analytic rope, 2 iterations x 1 episode of the
source scene) but real: real planning, physics and fine-tuning; the episode replayed is the
second, planned with the MDE fine-tuned after the first, so its tree is MDE-coloured.

Chromium (Debian's ``chromium``) is required, never skipped: ``.ci/run`` installs it when it is
missing. Set ``FOCUS_DRAKE_SCREENSHOTS=DIR`` to keep the screenshots (docs/results/
replay_screenshots/ were made that way).
"""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from focus_drake.cli import main as cli_main
from replay_masks import masks  # tests/support
from repo_scripts import load_script  # tests/support

WINDOW = (1024, 768)


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.fail("headless Chromium is needed for the browser tests: apt-get install -y "
                    "chromium (.ci/run installs it)")
    return path


def screenshot(html: Path, png: Path, virtual_ms: int, tmp: Path, attempts: int = 3,
               attempt_s: float = 90.0, fragment: str = "") -> np.ndarray:
    """Render ``html`` (with the URL ``fragment``, e.g. ``#t=end``) offline in headless Chromium
    after ``virtual_ms`` of (virtual) time.

    Headless Chromium sometimes hangs on exit after writing the screenshot (seen once in a full
    suite on the loaded machine): once the PNG is complete the browser gets 10 s to exit and is
    then killed (its own process group only). It also sometimes never finishes its virtual-time
    budget with software WebGL (seen on an idle machine: no screenshot after minutes), so an
    attempt that has written nothing after ``attempt_s`` is killed and the same render is
    started again, up to ``attempts`` times; the assertions on the image are unchanged."""
    for attempt in range(attempts):
        if _render(html, png, virtual_ms, tmp, attempt_s, tag=f"{png.stem}_{attempt}", fragment=fragment):
            break
    assert png.exists() and png.stat().st_size > 0, (tmp / f"chromium_{png.stem}_{attempt}.log").read_text()[-2000:]
    import matplotlib.image as mpimg

    image = mpimg.imread(str(png))[..., :3]
    assert image.shape[:2] == (WINDOW[1], WINDOW[0]), image.shape
    return (image * 255).astype(int) if image.dtype != np.uint8 else image.astype(int)


def _render(html: Path, png: Path, virtual_ms: int, tmp: Path, attempt_s: float, tag: str,
            fragment: str = "") -> bool:
    """One headless-Chromium render of ``html`` into ``png``; True if a PNG was written."""
    import signal
    import time

    profile = tmp / f"chromium_profile_{tag}"
    if png.exists():
        png.unlink()
    cmd = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={profile}", "--hide-scrollbars",
           f"--window-size={WINDOW[0]},{WINDOW[1]}", f"--virtual-time-budget={virtual_ms}",
           f"--screenshot={png}", html.resolve().as_uri() + fragment]
    env = dict(os.environ, DBUS_SESSION_BUS_ADDRESS="disabled:")
    with open(tmp / f"chromium_{tag}.log", "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=log, env=env, start_new_session=True)
        deadline, last_size = time.time() + attempt_s, -1
        try:
            while proc.poll() is None and time.time() < deadline:
                size = png.stat().st_size if png.exists() else -1
                if size > 0 and size == last_size:  # written and no longer growing
                    try:
                        proc.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        pass
                    break
                last_size = size
                time.sleep(1.0)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    return png.exists() and png.stat().st_size > 0


def project(points, camera, target, fov_deg=75.0, size=WINDOW) -> np.ndarray:
    """Pixel (column, row) of world points in Meshcat's default perspective camera."""
    camera, target = np.asarray(camera, float), np.asarray(target, float)
    f = target - camera
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(points, float).reshape(-1, 3) - camera
    x, y, z = d @ r, d @ u, d @ f
    t = np.tan(np.radians(0.5 * fov_deg))
    aspect = size[0] / size[1]
    col = (x / (z * t * aspect) + 1.0) * 0.5 * size[0]
    row = (1.0 - y / (z * t)) * 0.5 * size[1]
    return np.stack([col, row], axis=1)


def near(mask, pixels, radius=25) -> float:
    """Fraction of ``pixels`` with a ``mask`` pixel within ``radius``."""
    hits = 0
    for c, r in np.round(pixels).astype(int):
        r0, r1, c0, c1 = max(r - radius, 0), r + radius + 1, max(c - radius, 0), c + radius + 1
        hits += bool(mask[r0:r1, c0:c1].any())
    return hits / max(len(pixels), 1)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun
    from focus_drake.rope.scenario import load_scenario

    torch.set_num_threads(1)
    example = load_script("examples/plan_execute_replan.py", "example_loop")
    root = tmp_path_factory.mktemp("replay_run")
    dynamics, _mde, _origin, _mde_origin = example.make_models(load_scenario("source_rope"), quick=True)
    save_dynamics(dynamics, root / "stand_in.pt")
    cfg = OnlineConfig(method="focus", scenario="source_rope", pretrained=str(root / "stand_in.pt"),
                       iterations=2, episodes_per_iteration=1, attempts_per_episode=2,
                       max_actions_per_plan=3, planner_time_limit_s=120.0, planner_max_extensions=40,
                       planner_num_candidates=16, planner_smoothing_tries=3, dynamics_epochs=1,
                       mde_epochs_initial=2, mde_epochs=1, seed=1)
    OnlineRun(root / "run", cfg).run(progress=False)
    from focus_drake.runs.online.evaluate import evaluate_run

    evaluate_run(root / "run", episodes_per_iteration=1, iterations=[1], progress=False)
    return root / "run"


def test_run_records_plans_and_view_replays_an_episode(run_dir, tmp_path, capsys):
    from focus_drake.runs.plan_records import load_episode_plans

    rows = [json.loads(p.read_text()) for p in sorted((run_dir / "episodes").glob("*.json"))]
    for k, row in enumerate(rows):
        plans = load_episode_plans(run_dir / "plans" / f"plans_{k:06d}.npz")
        assert len(plans) == row["plans"] >= 1
        assert all(len(p["tree_points"]) == len(p["tree_parents"]) >= 1 for p in plans)
    # Episode 1 planned with the MDE trained after iteration 0: its edges carry errors.
    assert np.isfinite(load_episode_plans(run_dir / "plans" / "plans_000001.npz")[0]["tree_errors"][1:]).all()
    out = tmp_path / "episode.html"
    assert cli_main(["view", "--run", str(run_dir), "--episode", "1", "--record", str(out)]) == 0
    text = capsys.readouterr().out
    assert "replay:" in text and out.stat().st_size > 100_000
    # An evaluation episode (its trajectory and plans recorded by evaluate_run).
    evaluated = tmp_path / "evaluation.html"
    assert cli_main(["view", "--run", str(run_dir), "--eval-iteration", "1", "--episode", "0",
                     "--record", str(evaluated)]) == 0
    assert evaluated.stat().st_size > 100_000
    # A missing episode is one clear line.
    assert cli_main(["view", "--run", str(run_dir), "--episode", "7", "--record", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--episode 7: run" in err and "no online episode 7 (recorded: 0-1)" in err


def test_view_run_refuses_a_port_in_use_before_writing_the_replay(run_dir, tmp_path, capsys, monkeypatch):
    import socket

    monkeypatch.chdir(tmp_path)  # where the default episode_000001.html would go
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        assert cli_main(["view", "--run", str(run_dir), "--episode", "1", "--port", str(port),
                         "--duration", "0.1"]) == 2
    assert capsys.readouterr().err == (f"focus-drake view: --port {port}: in use (another Meshcat or "
                                       f"server?); choose another or omit --port\n")
    assert list(tmp_path.iterdir()) == []


def test_replay_final_frame_in_headless_chromium(run_dir, tmp_path):
    from focus_drake.data import load_trajectory
    from focus_drake.runs.episode_replay import replay_recorded_episode

    out = tmp_path / "episode.html"
    summary = replay_recorded_episode(run_dir, 1, out)
    assert summary["max_state_deviation"] < 1e-6  # the re-simulation is the recorded episode
    states = load_trajectory(run_dir / "data" / "traj_000001.npz")["states"]
    assert len(states) >= 2
    keep = os.environ.get("FOCUS_DRAKE_SCREENSHOTS")
    shots = Path(keep) if keep else tmp_path
    shots.mkdir(parents=True, exist_ok=True)
    # The final frame through the replay's own #t=end (focus_drake.viz.replay_html): paused at the
    # end once loaded. Playing the whole episode in virtual time instead (duration + 3 s) took
    # 15-60 s with software WebGL and sometimes never finished (3 attempts of 90 s, session 16).
    final = screenshot(out, shots / "source_episode_final_frame.png", 3000, tmp_path, fragment="#t=end")
    start = screenshot(out, shots / "source_episode_first_frame.png", 300, tmp_path)

    # Not blank: many colours, real contrast.
    assert final.std() > 10 and len(np.unique(final.reshape(-1, 3), axis=0)) > 500
    m_final, m_start = masks(final), masks(start)
    camera, target = summary["camera"], summary["camera_target"]
    goal_px = project(summary["goal"], camera, target)
    rope_px = project(states[-1][:75].reshape(25, 3)[::3], camera, target)
    assert np.all((goal_px >= 0) & (goal_px < WINDOW)), goal_px  # the goal is in the frame
    assert near(m_final["goal"], goal_px, radius=15) == 1.0  # the goal's blue where it is
    assert near(m_final["rope"], rope_px) >= 0.8  # the rope's orange along the final rope
    # The last plan's tree and planned rope (green) are on at the final frame, off at the start.
    assert m_final["green"].sum() > 300
    assert m_final["green"].sum() > 5 * max(m_start["green"].sum(), 1)


def test_live_view_draws_the_workspace_and_the_goals():
    from pydrake.geometry import Meshcat, MeshcatParams

    from focus_drake.rope.scenario import load_scenario
    from focus_drake.viz import draw_goals, draw_workspace

    meshcat = Meshcat(MeshcatParams(host="127.0.0.1"))
    s = load_scenario("target_rope")
    draw_workspace(meshcat, s.workspace.lower, s.workspace.upper)
    draw_goals(meshcat, [t.goal for t in s.tasks], 0.045, names=[t.name for t in s.tasks])
    assert meshcat.HasPath("/focus/workspace")
    for t in s.tasks:
        assert meshcat.HasPath(f"/focus/goals/{t.name}")
    # The verb itself, live for a moment (no actions).
    assert cli_main(["view", "--scenario", "source_rope", "--actions", "0", "--duration", "0.1"]) == 0


def test_view_record_keeps_the_workspace_and_every_goal(tmp_path, capsys):
    """``view --scenario target_rope --record`` writes the workspace box and every task's goal into
    the replay (the rope style's draw_scene_goals), as the live view shows them."""
    import base64
    import re

    import msgpack

    from focus_drake.rope.scenario import load_scenario

    html = tmp_path / "scene.html"
    assert cli_main(["view", "--scenario", "target_rope", "--actions", "1", "--record", str(html)]) == 0
    assert f"replay: {html}" in capsys.readouterr().out
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html.read_text())
    commands = [msgpack.unpackb(base64.b64decode(b), raw=False, strict_map_key=False) for b in blobs]
    paths = {c.get("path") for c in commands}
    tasks = load_scenario("target_rope").tasks
    assert len(tasks) == 12 and {f"/focus/goals/{t.name}" for t in tasks} <= paths
    assert any(p and p.startswith("/focus/workspace") for p in paths)
