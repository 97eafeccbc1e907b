"""Run Python code with pydrake made unimportable (used by tests/core/test_no_pydrake.py).

``python tests/core/pydrake_blocker.py -m pytest ARGS`` or ``... -c CODE`` installs a
``sys.meta_path`` finder that raises ImportError for ``pydrake`` and every ``pydrake.*`` module
before anything else is imported, then runs pytest (with ARGS) or CODE. At exit it checks that
no pydrake module got into ``sys.modules`` by any other route (exit code 3 if one did).
"""

from __future__ import annotations

import importlib.abc
import sys


class PydrakeBlocker(importlib.abc.MetaPathFinder):
    """Refuses pydrake: ``import pydrake`` and ``from pydrake.x import y`` raise ImportError."""

    attempts: list[str] = []

    def find_spec(self, fullname, path=None, target=None):
        if fullname == "pydrake" or fullname.startswith("pydrake."):
            PydrakeBlocker.attempts.append(fullname)
            raise ImportError(f"pydrake is blocked in this process (import of {fullname})")
        return None


def install() -> None:
    for name in [m for m in sys.modules if m == "pydrake" or m.startswith("pydrake.")]:
        del sys.modules[name]
    sys.meta_path.insert(0, PydrakeBlocker())


def loaded_pydrake() -> list[str]:
    return sorted(m for m in sys.modules if m == "pydrake" or m.startswith("pydrake."))


def main(argv: list[str]) -> int:
    install()
    if argv[:2] == ["-m", "pytest"]:
        import pytest

        code = int(pytest.main(argv[2:]))
    elif argv[:1] == ["-c"]:
        exec(compile(argv[1], "<no-pydrake>", "exec"), {"__name__": "__main__"})
        code = 0
    else:
        raise SystemExit("usage: pydrake_blocker.py (-m pytest ARGS | -c CODE)")
    if loaded_pydrake():
        print(f"pydrake modules were loaded despite the blocker: {loaded_pydrake()}", file=sys.stderr)
        return 3
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
