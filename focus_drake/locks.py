"""One writer per folder, and child processes that do not outlive their parent.

:class:`FolderLock` takes an exclusive ``fcntl.flock`` on ``<folder>/.focus_drake.lock`` and
writes the holder's PID into it. The kernel drops a flock when its process dies (kill -9
included), so a lock is never stale: the file may stay behind, the lock does not. A second
writer is refused at once with :class:`FolderLockedError` naming the holder's PID::

    with FolderLock(out_dir, "collect"):
        ...  # write into out_dir

A flock belongs to the open file description: a second ``FolderLock`` on the same folder in
the same process is refused too (``reentrant`` counts nested acquisitions by one object).
Spawned children (multiprocessing's "spawn") do not inherit the descriptor, and work inside
the lock holder's folder on its behalf.

:func:`exit_with_parent` (called first thing in a child process) makes the child die with
its parent: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux, plus a watchdog thread that polls
the parent's PID elsewhere; it also leaves Ctrl-C (SIGINT, sent to the whole process group) to
the parent, which ends its children and prints one line (focus_drake.cli).
"""

from __future__ import annotations

import fcntl
import os
import threading
from pathlib import Path

from focus_drake.errors import OutputPathError, UserError

LOCK_NAME = ".focus_drake.lock"


class FolderLockedError(UserError, RuntimeError):
    """Another process holds the folder's lock (the message names its PID)."""


class FolderLock:
    """Exclusive, stale-safe lock on a folder (created if missing); a context manager."""

    def __init__(self, folder, what: str = "focus-drake"):
        self.folder = Path(folder)
        self.what = what
        self._fd = None

    @property
    def path(self) -> Path:
        return self.folder / LOCK_NAME

    def acquire(self) -> "FolderLock":
        if self._fd is not None:
            return self
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            raise OutputPathError(f"{self.folder}: exists and is not a folder") from None
        except NotADirectoryError:
            raise OutputPathError(f"{self.folder}: a parent of it is a file, not a folder") from None
        except PermissionError:
            raise OutputPathError(f"{self.folder}: not writable (permission denied)") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            who = f"PID {holder}" if holder else "another process"
            raise FolderLockedError(
                f"{self.folder} is being written by {who} (lock file {self.path}); wait for it "
                f"to finish or stop it, or choose another folder") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {self.what}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)  # no PID left behind for a reader to misattribute
        except OSError:
            pass
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self):
        self.release()


def _read_pid(fd) -> int | None:
    try:
        text = os.pread(fd, 64, 0).decode(errors="replace").split()
        return int(text[0]) if text else None
    except (OSError, ValueError):
        return None


def lock_holder(folder) -> int | None:
    """PID of the process holding ``folder``'s lock, None if nobody holds it."""
    path = Path(folder) / LOCK_NAME
    if not path.exists():
        return None
    fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read_pid(fd) or -1
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def exit_with_parent(parent_pid: int | None = None, poll_s: float = 1.0) -> None:
    """Make this (child) process exit when its parent dies.

    Linux: the kernel sends SIGKILL when the parent thread exits (PR_SET_PDEATHSIG). Elsewhere,
    and as a backstop, a daemon thread polls ``os.getppid()``. The child ignores SIGINT: Ctrl-C
    is the parent's to handle (it ends its children). ``parent_pid``: the parent's PID
    as the parent saw it; if it already died before this call, exit now.
    """
    parent = parent_pid if parent_pid is not None else os.getppid()
    import signal

    from focus_drake.interrupts import ignore_ctrl_c_in_child

    # Ctrl-C reaches the whole process group: the parent handles it (one line) and ends its
    # children, which would otherwise each print a KeyboardInterrupt traceback. A child that
    # its parent started inside children_ignore_ctrl_c() had SIGINT blocked until here.
    ignore_ctrl_c_in_child()
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(1)

    def watch():
        import time

        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
