"""Moved to :mod:`focus_drake.rope.station_parts`. This old name stays importable for one release: it is the
same module object (``sys.modules`` alias), so ``import focus_drake.station_parts`` and patching its names act on
:mod:`focus_drake.rope.station_parts` itself."""

import sys

from focus_drake.rope import station_parts as _moved

sys.modules[__name__] = _moved
