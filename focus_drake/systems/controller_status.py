"""Moved to :mod:`focus_drake.rope.systems.controller_status`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.systems.controller_status`` and patching its names act on
:mod:`focus_drake.rope.systems.controller_status` itself."""

import sys

from focus_drake.rope.systems import controller_status as _moved

sys.modules[__name__] = _moved
