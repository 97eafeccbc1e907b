"""Moved to :mod:`focus_drake.runs.collect`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.collect`` and patching its names act on
:mod:`focus_drake.runs.collect` itself."""

import sys

from focus_drake.runs import collect as _moved

sys.modules[__name__] = _moved
