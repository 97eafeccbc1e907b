"""Moved to :mod:`focus_drake.rope.systems.rope_sensor`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.systems.rope_sensor`` and patching its names act on
:mod:`focus_drake.rope.systems.rope_sensor` itself."""

import sys

from focus_drake.rope.systems import rope_sensor as _moved

sys.modules[__name__] = _moved
