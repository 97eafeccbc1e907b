"""Moved to :mod:`focus_drake.water.domain`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.domains.water`` and patching its names act on
:mod:`focus_drake.water.domain` itself."""

import sys

from focus_drake.water import domain as _moved

sys.modules[__name__] = _moved
