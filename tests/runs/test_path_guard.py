"""The tests' path guard (tests/support/path_guard) on a fresh machine: what a library does the
first time it runs there is not a test touching outside data, and what a test does read outside
is still caught."""

import os
import subprocess
import sys
from pathlib import Path

GUARD = Path(__file__).resolve().parents[1] / "support" / "path_guard"
CHECKOUT = str(Path(__file__).resolve().parents[2])


def guarded(code: str, tmp_path: Path, **env) -> list[str]:
    """Run ``code`` in a Python subprocess with the guard installed (as every test subprocess
    has it) but logging to a file of its own; the outside paths it logged."""
    log = tmp_path / "outside.log"
    log.touch()
    environ = {**os.environ, "PYTHONPATH": os.pathsep.join([str(GUARD), CHECKOUT]),
               "FOCUS_DRAKE_PATH_GUARD_LOG": str(log), "FOCUS_DRAKE_PATH_GUARD_ROOT": CHECKOUT, **env}
    subprocess.run([sys.executable, "-c", code], env=environ, check=True, timeout=120, cwd=tmp_path)
    return log.read_text().splitlines()


def test_matplotlib_building_its_font_cache_is_allowed(tmp_path):
    # A fresh machine has no ~/.cache/matplotlib: the first figure with text builds the font
    # cache, which lists the user font folders ~/.local/share/fonts and ~/.fonts. On the new
    # machine of session 18 this failed test_evaluation.py::test_summarize_over_seeds_and_plot.
    config = tmp_path / "mplconfig"
    config.mkdir()
    code = ("import matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot as plt; "
            "fig = plt.figure(); fig.text(0.5, 0.5, 'x'); fig.savefig('f.png')")
    assert guarded(code, tmp_path, MPLCONFIGDIR=str(config)) == []
    assert list(config.glob("fontlist-*.json")), "matplotlib did not build a font cache: the test tested nothing"
    assert (tmp_path / "f.png").stat().st_size > 0


def test_a_read_outside_is_still_caught(tmp_path):
    # The font folders are allowed by name: the home folder itself, and data folders, are not.
    home = Path(os.path.expanduser("~"))
    code = (f"import contextlib, os\nos.listdir({str(home)!r})\n"
            "with contextlib.suppress(OSError):\n    open('/work/data/x.csv')\n")
    logged = guarded(code, tmp_path)
    assert any(line.startswith(f"os.listdir {home} ") for line in logged), logged
    assert any(line.startswith("open /work/data/x.csv ") for line in logged), logged
