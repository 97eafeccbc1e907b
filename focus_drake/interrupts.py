"""Ctrl-C of a command with worker processes: one press stops the command, a second one in
quick succession does not disturb its clean-up, and no child process sees either.

A terminal sends SIGINT to the whole process group: the command's process and each of its
children. Three things make that one clean stop (one line on stderr, exit code 130, no worker
left; focus_drake.cli):

* :func:`ctrl_c_once` (the command's process): the first SIGINT raises ``KeyboardInterrupt`` as
  Python's default handler does; another within ``REPEAT_IGNORED_S`` is ignored, so that it
  cannot raise a second ``KeyboardInterrupt`` in the middle of the clean-up the first one
  started (``Pool.terminate()`` left half done, a traceback from a ``finally`` block). Once
  the command has printed its line, its process ignores SIGINT until it exits (``keep_ignoring``).
* :func:`children_ignore_ctrl_c` (around starting child processes): children start with SIGINT
  blocked, from their first instruction on, until :func:`ignore_ctrl_c_in_child` (called by
  focus_drake.locks.exit_with_parent, first thing in every child) sets it to ignored, which also
  discards a SIGINT that came while it was blocked. Without it a child started by
  multiprocessing's "spawn" runs several seconds of imports (torch, pydrake) with Python's
  default handler, and a Ctrl-C then prints one traceback per child.
* :func:`forget_handled_keyboard_interrupt`: see there (one Ctrl-C during pydrake's import).

SIGTERM (``kill PID``, a batch scheduler's stop, ``systemctl stop``) is taken as Ctrl-C is, the
same clean-up, as :class:`Terminated` (a ``KeyboardInterrupt``): the command prints one line
``focus-drake VERB: terminated (SIGTERM); <what continues the work>`` and exits with 143
(128 + 15, the code the default action gave, silently: issue 30). Children start with SIGTERM
blocked too and set it back to its default action (a pool's ``terminate()`` sends SIGTERM).

The race these close (issue 27): after ``main()`` returned 130, the interpreter's shut-down
runs the atexit handlers (a SIGINT there: "Exception ignored in atexit callback" and a
traceback), then resets SIGINT to its default action (``_PySignal_Fini``) and tears down the
modules of torch and pydrake, which takes a second or more on a loaded machine: a SIGINT in
that window kills the process by signal, exit status -2, with nothing printed after the one
line. Measured with the command of tests/runs/test_interrupt.py (load 12-19 on 2 cores): a
second SIGINT 0.6 s and 1.5 s after the first ended ``online --workers 2`` with -2.
"""

from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager

_HAVE_SIGMASK = hasattr(signal, "pthread_sigmask")
# A second Ctrl-C this soon after the first is taken for the same request to stop; a later one
# interrupts again (the first one's KeyboardInterrupt may have been swallowed by a library's
# bare ``except:``, or the clean-up may hang).
REPEAT_IGNORED_S = 5.0


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C raises ``KeyboardInterrupt`` (so every clean-up of an
    interrupt runs for it too); the command reports it as SIGTERM, exit code 143."""


def exit_code(signum) -> int:
    """The exit code of a command stopped by ``signum``: 128 + its number (130, 143)."""
    return 128 + int(signum)


def stop_words(signum) -> str:
    """How the one line names the stop: ``interrupted`` (Ctrl-C), ``terminated (SIGTERM)``."""
    return "terminated (SIGTERM)" if signum == signal.SIGTERM else "interrupted"


class CtrlC:
    """What :func:`ctrl_c_once` saw: ``pressed`` once a SIGINT (or SIGTERM) came, ``signum``
    the first one's number. Set ``handled`` once the interrupt has reached the code that ends
    the command (its one line, the return): from then on every SIGINT or SIGTERM is ignored,
    however long after the first it comes (a clean-up slowed by a loaded machine can outlast
    ``REPEAT_IGNORED_S``, and a second Ctrl-C right after the line then raised in the
    command's last ``finally``)."""

    def __init__(self):
        self.first_at = None
        self.signum = signal.SIGINT
        self.handled = False

    @property
    def pressed(self) -> bool:
        return self.first_at is not None

    def _handler(self, signum, frame):
        now = time.monotonic()
        if self.handled:
            return  # the command is ending: nothing is left to interrupt
        if self.first_at is not None and now - self.first_at < REPEAT_IGNORED_S:
            return  # the clean-up that the first one started goes on undisturbed
        self.first_at = now
        self.signum = signum
        raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt


@contextmanager
def ctrl_c_once(keep_ignoring: bool = False):
    """Inside: a SIGINT raises ``KeyboardInterrupt`` and a SIGTERM :class:`Terminated`;
    another one of either within ``REPEAT_IGNORED_S`` is ignored. Yields the :class:`CtrlC`
    state.

    On leaving, Python's default handler is put back, except when SIGINT came and
    ``keep_ignoring`` is set: a process's own command (the console script, ``python -m``)
    then ignores SIGINT until it exits, since one during the interpreter's shut-down would
    kill it by signal (SIGTERM likewise). A caller's own handler (or SIG_IGN, SIG_DFL for
    SIGINT; anything but SIG_DFL for SIGTERM) is left as it is, and so is everything off the
    main thread (signals are not its to set)."""
    state = CtrlC()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return
    # Each signal on its own: a background job of a script has SIGINT ignored, and SIGTERM
    # still deserves its line there.
    taken = {sig: restore for sig, default, restore in (
        (signal.SIGINT, signal.default_int_handler, signal.default_int_handler),
        (signal.SIGTERM, signal.SIG_DFL, signal.SIG_DFL)) if signal.getsignal(sig) is default}
    for sig in taken:
        signal.signal(sig, state._handler)
    try:
        yield state
    finally:
        if state.pressed:
            forget_handled_keyboard_interrupt()
        for sig, restore in taken.items():
            signal.signal(sig, signal.SIG_IGN if state.pressed and keep_ignoring else restore)


def forget_handled_keyboard_interrupt() -> None:
    """Clear CPython's record that a ``KeyboardInterrupt`` left a ``PyRun_*`` call.

    CPython (3.8 to 3.12) sets the C global ``_Py_UnhandledKeyboardInterrupt`` whenever a
    ``KeyboardInterrupt`` propagates out of code run by ``PyRun_String``, and ``python -m``
    then ends the process by SIGINT (status -2) however the program exits, even when Python
    code caught the interrupt further up. pydrake's extension modules run such code while they
    are imported (pybind11's ``py::exec``), and the commands import pydrake during their
    checks: one Ctrl-C in those seconds printed the one line and then ended with -2 (measured:
    a SIGINT 4 s after the start of ``online``). Once the command has handled the interrupt,
    it is handled. Elsewhere (no such symbol) this does nothing."""
    try:
        import ctypes

        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0
    except (ValueError, AttributeError, OSError):
        pass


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
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def ignore_ctrl_c_in_child() -> None:
    """In a child process: SIGINT ignored, then unblocked (a SIGINT that came while it was
    blocked by :func:`children_ignore_ctrl_c` is discarded by the first step); SIGTERM back
    to its default action (a forked child inherits the parent's handler), then unblocked (one
    that came meanwhile ends the child, as it was meant to)."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    except ValueError:  # not the main thread: signals are not this thread's to set
        return
    if _HAVE_SIGMASK:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
