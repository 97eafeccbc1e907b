"""Moved to :mod:`focus_drake.runs.validation`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.validation`` and patching its names act on
:mod:`focus_drake.runs.validation` itself."""

import sys

from focus_drake.runs import validation as _moved

sys.modules[__name__] = _moved
