"""The files of a folder, to assert that a refused or interrupted command lost or changed none."""

from __future__ import annotations

import hashlib
from pathlib import Path

from focus_drake.locks import LOCK_NAME


def tree_hash(root: Path) -> dict:
    """{relative path: sha256} of every file under ``root`` (the lock file, which holds no
    data, left out)."""
    out = {}
    for p in sorted(Path(root).rglob("*")):
        if p.is_file() and p.name != LOCK_NAME:
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out
