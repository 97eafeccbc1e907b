"""A non-editable install (a built wheel) still finds the models and the scenario files."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _build_wheel(tmp_path) -> Path:
    """Build the wheel from a clean copy of the sources (setuptools' build/ folder in the
    checkout could carry stale modules into the wheel)."""
    import shutil

    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("focus_drake", "models", "diagrams"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--no-build-isolation", "-w", str(tmp_path / "wheel"), str(src)],
                   check=True, capture_output=True, cwd=tmp_path)
    (wheel,) = (tmp_path / "wheel").glob("focus_drake-*.whl")
    return wheel


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built once for both tests (each installs it into a folder of its own)."""
    return _build_wheel(tmp_path_factory.mktemp("wheel_build"))


def test_wheel_ships_models_and_scenarios(wheel, tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target",
                    str(tmp_path / "site"), str(wheel)], check=True, capture_output=True)
    code = (
        "import focus_drake, focus_drake.paths as p; from focus_drake.rope.scenario import load_scenario;"
        "print(focus_drake.__file__); print(p.models_dir()); print((p.models_dir() / 'package.xml').exists());"
        "print(load_scenario('source_rope').name)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=tmp_path, env={"PYTHONPATH": str(tmp_path / "site"), "PATH": "/usr/bin:/bin"})
    lines = out.stdout.split()
    assert lines[0].startswith(str(tmp_path / "site")), out.stdout
    assert lines[1].startswith(str(tmp_path / "site")) and lines[2] == "True"
    assert lines[3] == "source_rope"
    # Every package of the sources is in the wheel (pyproject lists them one by one), and the
    # per-domain run defaults ship with their packages.
    installed = tmp_path / "site" / "focus_drake"
    for init in (REPO / "focus_drake").rglob("__init__.py"):
        rel = init.relative_to(REPO / "focus_drake")
        assert (installed / rel).is_file(), f"package {rel.parent} is missing from the wheel"
    for domain in ("rope", "water"):
        for kind in ("online", "validation"):
            assert (installed / domain / "configs" / f"{kind}.yaml").is_file(), (domain, kind)


def test_installed_command_runs_from_a_fresh_virtual_environment(wheel, tmp_path):
    """The wheel installed non-editable into a new venv (dependencies: the project venv's
    site-packages through a .pth file) runs its console script from an unrelated folder."""
    import sysconfig

    venv = tmp_path / "fresh"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   capture_output=True)
    python = venv / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    deps = sysconfig.get_paths()["purelib"]  # the project venv's: pydrake, torch, pip, ...
    # cmeel_pth: what the project venv's cmeel.pth runs (Pinocchio lives in its cmeel.prefix;
    # a .pth in a folder that a .pth adds is not read).
    (Path(site) / "focus_drake_test_deps.pth").write_text(deps + "\nimport cmeel_pth\n")
    # --ignore-installed: never touch the project venv's (editable) focus_drake.
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index",
                    "--ignore-installed", "--disable-pip-version-check", str(wheel)],
                   check=True, capture_output=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path),
           "DRAKE_ALLOW_NETWORK": "meshcat", "OMP_NUM_THREADS": "1"}
    where = subprocess.run([str(python), "-c", "import focus_drake; print(focus_drake.__file__)"],
                           check=True, capture_output=True, text=True, cwd=elsewhere, env=env)
    assert where.stdout.strip().startswith(site), where.stdout
    command = venv / "bin" / "focus-drake"
    assert command.exists()
    help_run = subprocess.run([str(command), "--help"], capture_output=True, text=True,
                              cwd=elsewhere, env=env)
    assert help_run.returncode == 0, help_run.stderr
    for verb in ("collect", "view", "online", "demo"):
        assert verb in help_run.stdout
    assert "plot" not in help_run.stdout.split()
    # The target station from the installed wheel (the robot's URDF through the package map,
    # Pinocchio's IK of the start, the controller), one action executed, recorded: without
    # Pinocchio importable the station's kinematics fail (ModuleNotFoundError, exit code 1).
    view = subprocess.run([str(command), "view", "--scenario", "target_rope", "--record", "replay.html",
                           "--actions", "1"], capture_output=True, text=True, cwd=elsewhere,
                          env=env, timeout=600)
    assert view.returncode == 0, view.stderr
    assert "INFO:drake" not in view.stderr, view.stderr  # Drake's INFO lines: not on the console
    html = elsewhere / "replay.html"
    assert html.stat().st_size > 100_000 and b"<html" in html.read_bytes()[:2000].lower()
    assert (Path(site) / "focus_drake" / "py.typed").is_file()  # type hints for users (PEP 561)
