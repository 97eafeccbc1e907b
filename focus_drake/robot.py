"""Moved to :mod:`focus_drake.rope.robot`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.robot`` and patching its names act on
:mod:`focus_drake.rope.robot` itself."""

import sys

from focus_drake.rope import robot as _moved

sys.modules[__name__] = _moved
