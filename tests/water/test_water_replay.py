"""``focus-drake plan --scenario target_watering --record plan.html`` writes a real Meshcat replay.

The replay is decoded the way the browser reads it: Drake's ``StaticHtml`` embeds every Meshcat
command as base64 msgpack; the checks read the scene objects, the plan's tree and planned
containers, the goal plate, and the recorded animation (the container's and the water's tracks
over the episode's simulated time).
"""

import base64
import re

import msgpack
import numpy as np

from focus_drake.cli import main

FPS = 64  # Meshcat recordings of the MeshcatVisualizer


def meshcat_commands(html: str) -> list[dict]:
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [msgpack.unpackb(base64.b64decode(b), raw=False, strict_map_key=False) for b in blobs]


def tracks(commands) -> dict:
    """{(path, property): keys} of the recorded animation."""
    (animation,) = [c for c in commands if c.get("type") == "set_animation"]
    return {(a["path"], t["name"]): t["keys"] for a in animation["animations"]
            for t in a["clip"]["tracks"]}


def test_plan_record_writes_a_watering_replay(tmp_path, capsys):
    html = tmp_path / "plan.html"
    assert main(["plan", "--scenario", "target_watering", "--task", "0", "--attempts", "1",
                 "--plan-time-limit", "2", "--record", str(html)]) == 0
    out = capsys.readouterr().out
    # The shipped watering model finds this pour in ~50 extensions (0.03 s): the 2 s budget is
    # not what decides the outcome.
    assert "task centre: success True" in out and f"replay: {html}" in out
    text = html.read_text()
    assert "<html" in text[:1000].lower()
    commands = meshcat_commands(text)
    objects = {c["path"] for c in commands if c.get("type") == "set_object"}
    # The scene (MeshcatVisualizer), the water boxes, the goal plate and the plan.
    assert any(p.startswith("/drake/visualizer/container/") for p in objects)
    assert any(p.startswith("/drake/visualizer/plant/") for p in objects)
    assert {"/water/control/box", "/water/target/box", "/focus/goal"} <= objects
    assert any(p.startswith("/focus/plan_0/tree/") for p in objects)
    planned = sorted(p for p in objects if re.fullmatch(r"/focus/plan_\d+/planned_container_\d{3}", p))
    assert planned, "no executed action was drawn"

    keys = tracks(commands)
    container = keys[("/drake/visualizer/container/container", ".position")]
    # One 4 s action per planned container, recorded at 64 frames per second.
    assert container[-1]["time"] == len(planned) * 4 * FPS - 1
    positions = np.array([k["value"] for k in container])
    assert np.ptp(positions[:, 0]) > 0.05  # the container moved
    # The water drawn each control tick (20 Hz) follows the volumes: it left the container.
    control = keys[("/water/control/box", ".scale")]
    target = keys[("/water/target/box", ".scale")]
    assert len(control) >= len(planned) * 80
    assert control[-1]["value"][2] < 0.5 * control[0]["value"][2]
    assert target[-1]["value"][2] > 100 * target[0]["value"][2]  # 1e-6: drawn empty
    # Each planned container is shown while its action runs (visibility switches in time).
    visible = keys[(planned[0], ".visible")]
    assert [k["value"] for k in visible][:2] in ([True, False], [False, True])
