"""Moved to the package :mod:`focus_drake.runs.online` (config, episode, finetune, run_folder,
workers, loop, evaluate). This old name stays importable for one release: it is the same module
object as the package (``sys.modules`` alias), with every name it had."""

import sys

from focus_drake.runs import online as _moved

sys.modules[__name__] = _moved
