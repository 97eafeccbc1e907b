"""Ctrl-C of a command with worker processes: the first SIGINT stops the command, every later one
is ignored, and no child process ever sees one.

A terminal sends SIGINT to the whole process group: the command's process and each of its
children. Two helpers make that one clean stop (one line on stderr, exit code 130, no worker
left; focus_drake.cli):

* :func:`ctrl_c_once` (the command's process): the first SIGINT raises ``KeyboardInterrupt`` as
  Python's default handler does, and sets SIGINT to ignored first. A second Ctrl-C while the
  command cleans up (the pool's workers being ended, the one line being printed, the interpreter
  shutting down) is dropped by the kernel instead of raising a second ``KeyboardInterrupt``
  somewhere in that clean-up.
* :func:`children_ignore_ctrl_c` (around starting child processes): children start with SIGINT
  blocked, from their first instruction on, until :func:`ignore_ctrl_c_in_child` (called by
  focus_drake.locks.exit_with_parent, first thing in every child) sets it to ignored, which also
  discards a SIGINT that came while it was blocked. Without it a child started by
  multiprocessing's "spawn" runs several seconds of imports (torch, pydrake) with Python's
  default handler, and a Ctrl-C then prints one traceback per child.

Why ignoring and not a second handler: a ``KeyboardInterrupt`` raised inside
``Pool.terminate()`` leaves workers un-joined, and one raised after the interpreter's shut-down
has reset SIGINT to its default action (``_PySignal_Fini``, after the atexit handlers) kills
the process by signal: exit status -2 and nothing printed after the one line.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

_HAVE_SIGMASK = hasattr(signal, "pthread_sigmask")


class CtrlC:
    """What :func:`ctrl_c_once` saw: ``pressed`` once the first SIGINT came."""

    def __init__(self):
        self.pressed = False

    def _first(self, signum, frame):
        # Ignored from now on: the clean-up that this KeyboardInterrupt starts must run to its
        # end, and a SIGINT that the kernel drops cannot kill the process during its shut-down.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        self.pressed = True
        raise KeyboardInterrupt


@contextmanager
def ctrl_c_once(keep_ignoring: bool = False):
    """Inside: the first SIGINT raises ``KeyboardInterrupt`` and later ones are ignored.

    On leaving, the handler found on entry is put back, except when SIGINT came and
    ``keep_ignoring`` is set: a process's own command (the console script, ``python -m``)
    keeps SIGINT ignored until it exits, since a second Ctrl-C during the interpreter's
    shut-down would otherwise kill it by signal. A caller's own handler (or SIG_IGN, SIG_DFL)
    is left as it is, and so is everything off the main thread (signals are not its to set)."""
    state = CtrlC()
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield state
        return
    signal.signal(signal.SIGINT, state._first)
    try:
        yield state
    finally:
        if not (state.pressed and keep_ignoring):
            signal.signal(signal.SIGINT, signal.default_int_handler)


@contextmanager
def children_ignore_ctrl_c():
    """Child processes started inside (``Pool(...)``, ``Process.start()``) start with SIGINT
    blocked, and so do the threads started inside (a pool's handler threads, which start the
    replacement of a worker that died): the blocked mask is inherited through fork and exec.
    In this thread a SIGINT waits, and is delivered (as ``KeyboardInterrupt``) on leaving.
    The children must call :func:`ignore_ctrl_c_in_child` first (exit_with_parent does).

    CPython starts its resource tracker the same way (bpo-33613); that start unblocks SIGINT
    in the calling thread when it ends, so the tracker is started here first."""
    if not _HAVE_SIGMASK:
        yield
        return
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def ignore_ctrl_c_in_child() -> None:
    """In a child process: SIGINT ignored, then unblocked (a SIGINT that came while it was
    blocked by :func:`children_ignore_ctrl_c` is discarded by the first step)."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: signals are not this thread's to set
        return
    if _HAVE_SIGMASK:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
