"""Moved to :mod:`focus_drake.water.station`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.water.scene`` and patching its names act on
:mod:`focus_drake.water.station` itself."""

import sys

from focus_drake.water import station as _moved

sys.modules[__name__] = _moved
