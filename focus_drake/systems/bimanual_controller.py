"""Moved to :mod:`focus_drake.rope.systems.bimanual_controller`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.systems.bimanual_controller`` and patching its names act on
:mod:`focus_drake.rope.systems.bimanual_controller` itself."""

import sys

from focus_drake.rope.systems import bimanual_controller as _moved

sys.modules[__name__] = _moved
