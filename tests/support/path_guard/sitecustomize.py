"""The tests' guard against files outside the checkout (issue 27): an audit hook that records
every path a test process opens, lists, creates, renames or removes outside the places a test
may touch. The next machine has none of this one's data folders, so a test that reads one
passes only where it was written; the guard makes it fail there too.

The pytest process installs it from tests/conftest.py; every Python subprocess a test starts
installs it at start-up as ``sitecustomize`` (conftest puts this folder first on PYTHONPATH
and names the log in FOCUS_DRAKE_PATH_GUARD_LOG), and appends what it saw to that log, which
conftest reads after each test.

Allowed: the checkout, the temporary folders, the Python installation and its packages, the
system's own folders (/usr, /etc, /proc, ...) and the per-user caches and settings of the
libraries (~/.cache, ~/.config: matplotlib, fontconfig; Ray's fixed-name probes of
~/ray_bootstrap_config.yaml and ~/.ray; the user font folders ~/.local/share/fonts and ~/.fonts,
which matplotlib lists when it builds its font cache, as it does on a machine that has none).
Everything else, for example /work/data, /home/someone or the project's ../shared, is outside.
"""

import os
import sys

LOG_ENV = "FOCUS_DRAKE_PATH_GUARD_LOG"
ROOT_ENV = "FOCUS_DRAKE_PATH_GUARD_ROOT"

# The audit events that name a path a process reads or writes (docs.python.org/3/library/audit_events.html).
_EVENTS = {"open": 0, "os.listdir": 0, "os.scandir": 0, "glob.glob": 0, "os.mkdir": 0, "os.remove": 0,
           "os.rmdir": 0, "os.rename": 0, "os.symlink": 1, "os.link": 1, "shutil.rmtree": 0,
           "shutil.copyfile": 0, "shutil.copytree": 0, "os.truncate": 0, "os.utime": 0}
_TWO_PATHS = {"os.rename", "os.link", "shutil.copyfile", "shutil.copytree"}
_HOME_FILES = ("ray_bootstrap_config.yaml", ".ray")
_SYSTEM = ("/usr", "/lib", "/lib32", "/lib64", "/bin", "/sbin", "/etc", "/proc", "/sys", "/dev", "/run",
           "/var/lib", "/var/cache")


def user_font_folders(home: str) -> tuple:
    """matplotlib's user font folders (font_manager.X11FontDirectories), which it lists when it
    builds its font cache: on a machine that has none (a fresh one), in the first test that
    draws text."""
    return (os.path.join(os.environ.get("XDG_DATA_HOME") or os.path.join(home, ".local", "share"), "fonts"),
            os.path.join(home, ".fonts"))


def allowed_roots(checkout: str) -> tuple:
    import site
    import tempfile

    home = os.path.expanduser("~")
    roots = {checkout, tempfile.gettempdir(), "/tmp", "/var/tmp", "/dev/shm", sys.prefix, sys.base_prefix,
             sys.exec_prefix, os.path.join(home, ".cache"), os.path.join(home, ".config"), *_SYSTEM,
             # what libraries look for in the home folder by a fixed name (not data): Ray's
             # dashboard probes its autoscaler's bootstrap file, Ray keeps its session files
             *(os.path.join(home, name) for name in _HOME_FILES), *user_font_folders(home)}
    try:
        roots.update(site.getsitepackages())
        roots.add(site.getusersitepackages())
    except AttributeError:  # an old virtualenv's site module
        pass
    for value in ("TMPDIR", "PYTEST_DEBUG_TEMPROOT"):
        if os.environ.get(value):
            roots.add(os.environ[value])
    roots |= {os.path.realpath(r) for r in roots}
    return tuple(sorted(r.rstrip("/") or "/" for r in roots))


class PathGuard:
    """Records the outside paths an audit event names (``self.seen``, in order, each once)."""

    def __init__(self, checkout: str, log: str | None = None):
        self.roots = allowed_roots(checkout)
        self.log = log
        self.seen: list[str] = []
        self._busy = False

    def outside(self, path) -> str | None:
        if isinstance(path, int) or path is None:
            return None
        try:
            path = os.fsdecode(os.fspath(path))
        except TypeError:
            return None
        if not path:
            return None
        full = os.path.normpath(path if os.path.isabs(path) else os.path.join(os.getcwd(), path))
        if self._inside(full) or self._inside(os.path.realpath(full)):  # a link into an allowed place
            return None
        return full

    def _inside(self, path: str) -> bool:
        return any(path == r or path.startswith(r + "/") for r in self.roots)

    def __call__(self, event, args):
        index = _EVENTS.get(event)
        if index is None or self._busy:
            return
        self._busy = True  # the guard's own file calls raise audit events too
        try:
            paths = args[:2] if event in _TWO_PATHS else args[index:index + 1]
            for path in paths:
                found = self.outside(path)
                if found is not None and found not in self.seen:
                    self.seen.append(found)
                    if self.log:
                        with open(self.log, "a") as log:
                            log.write(f"{event} {found} (pid {os.getpid()}: {' '.join(sys.argv)[:200]})\n")
        except Exception:  # a guard must never change what the code under test does
            pass
        finally:
            self._busy = False


def install(checkout: str, log: str | None = None) -> PathGuard:
    guard = PathGuard(checkout, log)
    sys.addaudithook(guard)
    return guard


# A subprocess of a test: guard it too, logging to the file the test session reads.
if os.environ.get(LOG_ENV) and os.environ.get(ROOT_ENV):
    install(os.environ[ROOT_ENV], os.environ[LOG_ENV])
