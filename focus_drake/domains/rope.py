"""Moved to :mod:`focus_drake.rope.domain`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.domains.rope`` and patching its names act on
:mod:`focus_drake.rope.domain` itself."""

import sys

from focus_drake.rope import domain as _moved

sys.modules[__name__] = _moved
