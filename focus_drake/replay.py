"""Moved to :mod:`focus_drake.rope.replay`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.replay`` and patching its names act on
:mod:`focus_drake.rope.replay` itself."""

import sys

from focus_drake.rope import replay as _moved

sys.modules[__name__] = _moved
