"""Moved to :mod:`focus_drake.rope.station`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.diagrams`` and patching its names act on
:mod:`focus_drake.rope.station` itself."""

import sys

from focus_drake.rope import station as _moved

sys.modules[__name__] = _moved
