"""Moved to :mod:`focus_drake.rope.kinematics`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.kinematics`` and patching its names act on
:mod:`focus_drake.rope.kinematics` itself."""

import sys

from focus_drake.rope import kinematics as _moved

sys.modules[__name__] = _moved
