"""Moved to :mod:`focus_drake.runs.stats`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.evaluation`` and patching its names act on
:mod:`focus_drake.runs.stats` itself."""

import sys

from focus_drake.runs import stats as _moved

sys.modules[__name__] = _moved
