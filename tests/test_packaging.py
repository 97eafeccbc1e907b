"""A non-editable install (a built wheel) still finds the models and the scenario files."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_wheel_ships_models_and_scenarios(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--no-build-isolation", "-w", str(tmp_path / "wheel"), str(REPO)],
                   check=True, capture_output=True, cwd=tmp_path)
    (wheel,) = (tmp_path / "wheel").glob("focus_drake-*.whl")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target",
                    str(tmp_path / "site"), str(wheel)], check=True, capture_output=True)
    code = (
        "import focus_drake, focus_drake.paths as p; from focus_drake.scenario import load_scenario;"
        "print(focus_drake.__file__); print(p.models_dir()); print((p.models_dir() / 'package.xml').exists());"
        "print(load_scenario('source_rope').name)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=tmp_path, env={"PYTHONPATH": str(tmp_path / "site"), "PATH": "/usr/bin:/bin"})
    lines = out.stdout.split()
    assert lines[0].startswith(str(tmp_path / "site")), out.stdout
    assert lines[1].startswith(str(tmp_path / "site")) and lines[2] == "True"
    assert lines[3] == "source_rope"
