"""Moved to :mod:`focus_drake.rope.scenario`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.scenario`` and patching its names act on
:mod:`focus_drake.rope.scenario` itself."""

import sys

from focus_drake.rope import scenario as _moved

sys.modules[__name__] = _moved
