"""Moved to :mod:`focus_drake.rope.target_scene`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.target_scene`` and patching its names act on
:mod:`focus_drake.rope.target_scene` itself."""

import sys

from focus_drake.rope import target_scene as _moved

sys.modules[__name__] = _moved
