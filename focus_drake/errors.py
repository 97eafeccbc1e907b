"""User errors: bad input that the command line reports as one line (exit code 2).

Every error a user can cause by what they pass (a file, a YAML field, a path, a number, a
folder another process is writing) is a :class:`UserError`. ``focus_drake.cli.main`` catches
``UserError`` once for every verb and prints ``focus-drake VERB: <message>`` on one line of
stderr with exit code 2; anything else is an internal error and keeps its traceback.

The domain error classes (``ScenarioError``, ``RunError``, ``CheckpointError``,
``UnknownDomainError``) derive from ``UserError`` as well as from the built-in class they always
were (``ValueError``, ``RuntimeError``, ``KeyError``), so existing ``except ValueError`` code
keeps working.

:func:`warn` prints one ``focus-drake: warning: ...`` line (for example for trajectory files
written before scenario fingerprints existed).
"""

from __future__ import annotations

import sys


class UserError(Exception):
    """Bad input from the user; the message names the file, field, flag or folder."""


class InputError(UserError, ValueError):
    """A command-line value or config field out of range or unparsable (names the flag/field)."""


class MissingInputError(UserError, FileNotFoundError):
    """An input file or folder that does not exist (names the path)."""


class OutputPathError(UserError, OSError):
    """An output path that cannot be written (a file where a folder is needed, read-only, ...)."""


class ExistingOutputError(UserError, FileExistsError):
    """An output that already holds results which would be overwritten (names the path)."""


class ScenarioError(UserError, ValueError):
    """A scenario file is missing, malformed or physically meaningless (message names the field)."""


class DataError(UserError, ValueError):
    """A dataset file that is unreadable, non-finite, of the wrong shape or of another scenario
    or seed (names the file and the array or field)."""


class UnknownDomainError(UserError, KeyError):
    """A domain name that is not in the domain table (:mod:`focus_drake.domains.table`); the
    message names it and the known ones. A ``KeyError`` as the lookups always raised, printed
    as its message (not quoted, as ``KeyError`` prints)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class TrainingError(UserError, RuntimeError):
    """Training diverged (a loss or normaliser is not finite); no checkpoint was written."""


def one_line(message) -> str:
    """A message on one line: its lines joined with '; ' (Drake and YAML errors span lines)."""
    parts = [p.strip() for p in str(message).splitlines() if p.strip()]
    return "; ".join(parts) if parts else type(message).__name__


def warn(message: str) -> None:
    """One warning line on stderr."""
    print(f"focus-drake: warning: {one_line(message)}", file=sys.stderr, flush=True)


# OS errors that come from the machine, not from the program (a full disk, a read-only mount,
# a permission, a path the file system refuses): the command line prints them as one line,
# exit code 2, like a user error. Any other OSError keeps its traceback.
MACHINE_ERRNOS = ("ENOSPC", "EDQUOT", "EROFS", "EACCES", "EPERM", "EIO", "ENAMETOOLONG", "ELOOP",
                  "EMFILE", "ENFILE", "EFBIG", "ENOTDIR", "EISDIR")


def os_error_line(exc: OSError) -> str | None:
    """``<file>: No space left on device (ENOSPC)`` for an OS error of MACHINE_ERRNOS, else None."""
    import errno
    import os

    name = errno.errorcode.get(getattr(exc, "errno", None) or -1)
    if name not in MACHINE_ERRNOS:
        return None
    where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
    return f"{where + ': ' if where else ''}{os.strerror(exc.errno)} ({name})"
