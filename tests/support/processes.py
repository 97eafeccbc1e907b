"""Processes seen through /proc: a process's children, whether one is alive, its command line."""

from __future__ import annotations

from pathlib import Path


def children(pid: int) -> list[int]:
    """Live (not zombie) child processes of ``pid``."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z"


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def start_reading_stderr(cmd, env, cwd, **popen_kwargs):
    """Start ``cmd`` with its stderr read into a growing bytearray by a thread (so that a
    command that writes a lot never blocks): (process, the bytearray, the thread)."""
    import os
    import subprocess
    import threading

    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=cwd,
                            **popen_kwargs)
    err = bytearray()

    def pump():
        while chunk := os.read(proc.stderr.fileno(), 4096):
            err.extend(chunk)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    return proc, err, reader


def wait_until_ready(proc, err: bytearray, ready, deadline: float, before: str) -> None:
    """Poll until ``ready(stderr so far, pid)`` holds, and fail if ``proc`` ended first (or at
    ``deadline``, a time.time())."""
    import time

    while not ready(err.decode(errors="replace"), proc.pid) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, f"finished or failed before {before}: {err.decode(errors='replace')[-2000:]}"


def assert_none_outlives(kids, what: str, grace_s: float = 20.0) -> None:
    """Every process of ``kids`` ends within ``grace_s`` (the command's workers die with it)."""
    import time

    gone = time.time() + grace_s
    while any(alive(k) for k in kids) and time.time() < gone:
        time.sleep(0.1)
    assert not any(alive(k) for k in kids), f"a worker process outlived the {what} command"
