"""Each checkpoint a user named is read from disk once per command.

A command checks its checkpoint flags when the command line is parsed
(:func:`focus_drake.input_checks.load_checkpoint_arg` loads each in full), and then the work
loads the same files again, often in several places (an online run: the configuration check,
the thresholds written to config.json, the first iteration's episodes and fine-tune). Inside
:func:`reading_each_once` (``focus_drake.cli.main`` runs every verb inside it), the payload a
check read is kept and every later read of the same file reuses it.

The same file means the same path, device, inode, modification time and size (``os.stat``):
a checkpoint rewritten meanwhile (atomic writes replace the inode) is read again. Only the
files the checks loaded are kept (``keep``), not the checkpoints a run writes and reads back,
so that a long command holds a few payloads, not one per iteration. Outside the context
nothing is kept (library calls read the file every time, as before).

Torch-free (imported by the command line before any verb runs).
"""

from __future__ import annotations

import copy
import os
from contextlib import contextmanager
from pathlib import Path

_KEPT: list = []  # a stack of {file identity: payload}, one per active reading_each_once


@contextmanager
def reading_each_once():
    """Within: the payloads :func:`keep` is given are reused by :func:`kept` (see the module
    docstring); they are dropped when the context ends."""
    _KEPT.append({})
    try:
        yield
    finally:
        _KEPT.pop()


def _identity(path) -> tuple:
    p = Path(path)
    st = os.stat(p)
    return (str(p.resolve()), st.st_dev, st.st_ino, st.st_mtime_ns, st.st_size)


def _fresh(payload):
    """A copy a caller may change without changing the kept payload: every field copied,
    the weights' dict too (its tensors are shared: the loaders copy them into the model)."""
    if not isinstance(payload, dict):
        return payload
    return {k: dict(v) if k == "state_dict" and isinstance(v, dict) else copy.deepcopy(v)
            for k, v in payload.items()}


def kept(path):
    """The payload kept for ``path`` (this very file, unchanged), or None."""
    if not _KEPT:
        return None
    payload = _KEPT[-1].get(_identity(path))
    return None if payload is None else _fresh(payload)


def keep(path, payload):
    """Keep ``payload``, just read from ``path``, for the rest of the context (nothing outside
    one); returns a copy to use."""
    if not _KEPT:
        return payload
    _KEPT[-1][_identity(path)] = payload
    return _fresh(payload)
