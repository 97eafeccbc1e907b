"""Moved to :mod:`focus_drake.rope.systems.gripper_driver`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.systems.gripper_driver`` and patching its names act on
:mod:`focus_drake.rope.systems.gripper_driver` itself."""

import sys

from focus_drake.rope.systems import gripper_driver as _moved

sys.modules[__name__] = _moved
