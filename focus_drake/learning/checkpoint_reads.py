"""A checkpoint a command checked is not read from disk again in the command's own process.

A command checks its checkpoint flags when the command line is parsed
(:func:`focus_drake.checks.inputs.load_checkpoint_arg` loads each in full); the work then loads
the same files again by path, in library code spread over the run (``adapt`` / ``validate``:
the training workflow; ``online``, ``sweep``, ``demo``: the configuration check, the thresholds
written to config.json, the first iteration's episodes and fine-tune). Inside
:func:`reading_each_once` (``focus_drake.cli.main`` runs every verb inside it), the payload a
check read is kept and every later read of the same file in this process reuses it, so that the
command uses the bytes it checked. This is for consistency, not speed: a read takes
milliseconds (``source_rope.pt``, 1.4 MB: about 3.5 ms). Processes a command starts (online's
episode workers, its background fine-tune) read the file themselves.

Why not hand the checked models to the command instead: that would serve ``plan`` alone (its
check and its run call the same ``plan_models``), while the other verbs load by path in library
code that also runs outside the command line; one mechanism serves every verb. ``plan`` builds
its models twice from one read (milliseconds).

The same file means the same path, device, inode, modification time and size (``os.stat``,
taken before the read, so that a file replaced while it is read is not kept under the new
file's identity): a checkpoint replaced meanwhile is read again, and checked again field by
field by its loader. Only the files the checks loaded are kept (``keep``), not the checkpoints
a run writes and reads back, so that a long command holds a few payloads, not one per
iteration. Outside the context nothing is kept (library calls read the file every time). The
kept payloads are a :class:`contextvars.ContextVar`: each thread has its own (two commands run
in two threads neither share nor drop each other's).

Torch-free (imported by the command line before any verb runs).
"""

from __future__ import annotations

import copy
import os
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

# {file identity: payload} of the innermost active reading_each_once, None outside one
_KEPT: ContextVar[dict | None] = ContextVar("focus_drake_checkpoint_reads", default=None)


@contextmanager
def reading_each_once():
    """Within: the payloads :func:`keep` is given are reused by :func:`kept` (see the module
    docstring); they are dropped when the context ends."""
    token = _KEPT.set({})
    try:
        yield
    finally:
        _KEPT.reset(token)


def identity(path) -> tuple:
    """What makes ``path`` the same file: its resolved path and ``os.stat`` (device, inode,
    modification time, size). Take it before reading the file."""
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


def kept(ident: tuple):
    """A copy of the payload kept for the file of identity ``ident`` (:func:`identity`), or
    None."""
    kept_here = _KEPT.get()
    payload = None if kept_here is None else kept_here.get(ident)
    return None if payload is None else _fresh(payload)


def keep(ident: tuple, payload):
    """Keep ``payload``, just read from the file of identity ``ident`` (taken before the
    read), for the rest of the context (nothing outside one); returns a copy to use."""
    kept_here = _KEPT.get()
    if kept_here is None:
        return payload
    kept_here[ident] = payload
    return _fresh(payload)
