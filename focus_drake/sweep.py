"""Moved to :mod:`focus_drake.runs.sweep`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.sweep`` and patching its names act on
:mod:`focus_drake.runs.sweep` itself."""

import sys

from focus_drake.runs import sweep as _moved

sys.modules[__name__] = _moved
