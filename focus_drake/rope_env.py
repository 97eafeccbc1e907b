"""Moved to :mod:`focus_drake.rope.env`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.rope_env`` and patching its names act on
:mod:`focus_drake.rope.env` itself."""

import sys

from focus_drake.rope import env as _moved

sys.modules[__name__] = _moved
