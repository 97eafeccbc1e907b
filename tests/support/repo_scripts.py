"""A script of the checkout (experiments/, benchmarks/, examples/) imported as a module, for the
tests of its functions: ``load_script("experiments/online_study.py")`` (one loader for every test)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def load_script(relative: str, name: str | None = None):
    """The module of ``ROOT/relative``, run once per call (``name``: its module name, default
    the file's stem)."""
    path = ROOT / relative
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
