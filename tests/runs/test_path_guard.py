"""The tests' path guard (tests/support/path_guard) on a fresh machine: what a library does the
first time it runs there is not a test touching outside data, and what a test does read outside
is still caught."""

import os
import subprocess
import sys
import uuid
from pathlib import Path

GUARD = Path(__file__).resolve().parents[1] / "support" / "path_guard"
CHECKOUT = str(Path(__file__).resolve().parents[2])


# A folder outside every allowed place on any machine, made up for this session and never
# created: the test only needs it not to exist (its home folder and its data folder are in it),
# so that it depends on no machine's files or HOME.
NOWHERE = Path(os.sep) / f"focus_drake_path_guard_nowhere_{uuid.uuid4().hex}"
HOME = str(NOWHERE / "home")
DATA = str(NOWHERE / "data")


def guarded(code: str, tmp_path: Path, **env) -> list[str]:
    """Run ``code`` in a Python subprocess with the guard installed (as every test subprocess
    has it) but logging to a file of its own, with HOME at :data:`HOME`; the outside paths it
    logged."""
    log = tmp_path / "outside.log"
    log.touch()
    environ = {k: v for k, v in os.environ.items() if k not in ("XDG_DATA_HOME", "MPL_IGNORE_SYSTEM_FONTS")}
    environ.update({"PYTHONPATH": os.pathsep.join([str(GUARD), CHECKOUT]), "HOME": HOME,
                    "FOCUS_DRAKE_PATH_GUARD_LOG": str(log), "FOCUS_DRAKE_PATH_GUARD_ROOT": CHECKOUT, **env})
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
    # The two font folders are allowed by name; the home folder, the font folders' neighbours
    # and data folders are not (and a read inside the font folders logs nothing).
    assert not NOWHERE.exists()
    outside = [HOME, f"{HOME}/.local/share/x.csv", f"{HOME}/.local/x.csv", f"{HOME}/.fontsx/x.csv",
               f"{HOME}/data.csv", f"{DATA}/x.csv"]
    code = ("import contextlib, os\n"
            f"with contextlib.suppress(OSError):\n    os.listdir({HOME!r})\n"
            f"for path in {outside[1:]!r}:\n"
            "    with contextlib.suppress(OSError):\n        open(path)\n"
            f"with contextlib.suppress(OSError):\n    open({HOME + '/.fonts/f.ttf'!r})\n"
            f"with contextlib.suppress(OSError):\n    open({HOME + '/.local/share/fonts/f.ttf'!r})\n")
    logged = [line.split(" ")[1] for line in guarded(code, tmp_path)]
    assert logged == outside


def test_a_run_leaves_no_guard_log_in_the_temporary_folder(tmp_path):
    # Each pytest process (the controller and every xdist worker: the same hook) logs to a folder
    # of its own in the temporary folder; they used to stay, one per process of every run (68 in
    # /tmp after a session's runs). One process here (-n 0: an xdist worker took 8-19 s to start).
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    environ = {**os.environ, "TMPDIR": str(tmp)}
    out = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "-n", "0",
                          "tests/core/test_random_action.py"], capture_output=True, text=True, cwd=CHECKOUT,
                         env=environ, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert " passed" in out.stdout, out.stdout[-2000:]
    assert sorted(p.name for p in tmp.glob("focus_drake_path_guard_*")) == []
