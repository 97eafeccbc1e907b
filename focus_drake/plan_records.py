"""Moved to :mod:`focus_drake.runs.plan_records`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.plan_records`` and patching its names act on
:mod:`focus_drake.runs.plan_records` itself."""

import sys

from focus_drake.runs import plan_records as _moved

sys.modules[__name__] = _moved
