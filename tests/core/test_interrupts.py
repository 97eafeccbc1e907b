"""focus_drake.interrupts in-process and with plain-Python children (no torch, no pydrake): the
first SIGINT raises, a quick second one is ignored, the handler found is put back (or SIGINT
stays ignored for the process's own command), children started inside
children_ignore_ctrl_c() start with SIGINT blocked, and a handled KeyboardInterrupt that left a
PyRun_String call no longer ends ``python -m`` by signal. SIGTERM is taken as Ctrl-C is
(``Terminated``, a KeyboardInterrupt; exit code 143), also where SIGINT is ignored (issue 30)."""

import ctypes
import os
import signal
import subprocess
import sys
import textwrap
import threading

import pytest
from focus_drake import interrupts
from focus_drake.interrupts import children_ignore_ctrl_c, ctrl_c_once, ignore_ctrl_c_in_child

pytestmark = pytest.mark.skipif(not hasattr(signal, "pthread_sigmask"), reason="POSIX signals")


@pytest.fixture(autouse=True)
def python_default_handler():
    """Each test starts and ends with Python's own SIGINT handler, SIGTERM's default action,
    and both unblocked."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def ctrl_c_to_this_thread():
    """SIGINT to the main thread only: a process-directed signal may go to any thread that does
    not block it (pytest-xdist's workers have a reader thread), which would interrupt the
    worker instead of the code under test."""
    signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)


def press_ctrl_c():
    ctrl_c_to_this_thread()
    for _ in range(1000):  # the handler runs at the next bytecode boundary
        pass


def test_the_first_ctrl_c_raises_a_quick_second_one_is_ignored_and_the_handler_comes_back():
    with pytest.raises(KeyboardInterrupt):
        with ctrl_c_once() as state:
            assert not state.pressed
            press_ctrl_c()
    assert state.pressed
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with ctrl_c_once() as state:
        try:
            press_ctrl_c()
        except KeyboardInterrupt:
            press_ctrl_c()  # during the clean-up: ignored
    assert state.pressed


def test_a_ctrl_c_long_after_the_first_interrupts_again(monkeypatch):
    monkeypatch.setattr(interrupts, "REPEAT_IGNORED_S", 0.0)  # the first one was swallowed
    with ctrl_c_once():
        for _ in range(2):
            with pytest.raises(KeyboardInterrupt):
                press_ctrl_c()


def test_once_handled_a_ctrl_c_however_late_is_ignored(monkeypatch):
    # The command has caught the first one and is printing its line and returning (cli.main):
    # a second Ctrl-C then, even after REPEAT_IGNORED_S (a clean-up slowed by a loaded machine:
    # seen in a CI run beside the study, test_interrupt.py's double Ctrl-C of `online`), must
    # not raise in its last `finally`.
    monkeypatch.setattr(interrupts, "REPEAT_IGNORED_S", 0.0)
    with ctrl_c_once() as state:
        try:
            press_ctrl_c()
        except KeyboardInterrupt:
            state.handled = True
            try:
                press_ctrl_c()
                press_ctrl_c()
            except KeyboardInterrupt:
                pytest.fail("a Ctrl-C after the interrupt was handled raised again")
    assert state.pressed and state.handled


def test_the_process_command_keeps_ignoring_ctrl_c_after_one():
    with ctrl_c_once(keep_ignoring=True):
        pass
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # no Ctrl-C: as found
    with ctrl_c_once(keep_ignoring=True):
        try:
            press_ctrl_c()
        except KeyboardInterrupt:
            pass
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    press_ctrl_c()  # the interpreter's shut-down cannot be interrupted


def test_a_callers_own_handler_is_left_alone():
    seen = []
    signal.signal(signal.SIGINT, lambda *_: seen.append(1))
    with ctrl_c_once(keep_ignoring=True):
        press_ctrl_c()
    assert seen == [1]


def test_children_started_inside_start_with_ctrl_c_blocked_and_this_thread_gets_it_after():
    probe = "import signal; print(signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, []))"
    with pytest.raises(KeyboardInterrupt):
        with children_ignore_ctrl_c():
            child = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
            press_ctrl_c()  # waits: blocked in this thread
        pytest.fail("the Ctrl-C that came while blocked was lost")
    assert child.stdout.strip() == "True"
    outside = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert outside.stdout.strip() == "False"


def test_the_child_discards_a_ctrl_c_that_came_while_blocked():
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    ctrl_c_to_this_thread()
    assert signal.SIGINT in signal.sigpending()
    ignore_ctrl_c_in_child()
    assert signal.SIGINT not in signal.sigpending()
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


@pytest.mark.parametrize("forget", [False, True])
def test_a_handled_interrupt_out_of_pyrun_string_exits_by_signal_unless_forgotten(tmp_path, forget):
    """CPython's flag, as pydrake's import sets it: ``python -m`` exits -2 (SIGINT) after
    returning 130, unless the interrupt is forgotten once handled."""
    (tmp_path / "pyrun_interrupted.py").write_text(textwrap.dedent(f"""
        import ctypes, sys
        from focus_drake.interrupts import forget_handled_keyboard_interrupt
        run = ctypes.pythonapi.PyRun_String
        run.restype, run.argtypes = ctypes.py_object, [ctypes.c_char_p, ctypes.c_int, ctypes.py_object, ctypes.py_object]
        try:
            run(b"raise KeyboardInterrupt", 257, {{}}, {{}})  # 257: Py_file_input
        except KeyboardInterrupt:
            if {forget}:
                forget_handled_keyboard_interrupt()
            sys.exit(130)
    """))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path)] + sys.path)}
    proc = subprocess.run([sys.executable, "-m", "pyrun_interrupted"], env=env, cwd=tmp_path, capture_output=True)
    assert proc.returncode == (130 if forget else -signal.SIGINT), proc.stderr.decode()


def test_forget_handled_keyboard_interrupt_clears_the_flag():
    flag = ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt")
    flag.value = 1
    try:
        interrupts.forget_handled_keyboard_interrupt()
        assert flag.value == 0
    finally:
        flag.value = 0


def sigterm_to_this_thread():
    signal.pthread_kill(threading.main_thread().ident, signal.SIGTERM)
    for _ in range(1000):
        pass


def test_sigterm_raises_terminated_a_quick_second_is_ignored_and_the_default_comes_back():
    with pytest.raises(interrupts.Terminated):
        with ctrl_c_once() as state:
            try:
                sigterm_to_this_thread()
            except interrupts.Terminated:
                sigterm_to_this_thread()  # during the clean-up: ignored
                raise
    assert state.pressed and state.signum == signal.SIGTERM
    assert interrupts.exit_code(state.signum) == 143
    assert interrupts.stop_words(state.signum) == "terminated (SIGTERM)"
    assert issubclass(interrupts.Terminated, KeyboardInterrupt)  # every Ctrl-C clean-up runs
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_sigterm_is_taken_where_sigint_is_ignored():
    """A background job of a script starts with SIGINT ignored: SIGTERM was then left at its
    default action too (exit 143, no line; found reproducing issue 30's case)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with pytest.raises(interrupts.Terminated):
        with ctrl_c_once(keep_ignoring=True):
            sigterm_to_this_thread()
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # as found
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN  # until the process exits


def test_a_child_ends_by_a_sigterm_that_came_while_blocked():
    """A forked child inherits the parent's SIGTERM handler; ignore_ctrl_c_in_child sets it
    back to its default, so a pool's terminate() (SIGTERM) ends the child, even one sent
    while it was starting (blocked)."""
    script = textwrap.dedent("""
        import os, signal
        from focus_drake.interrupts import ignore_ctrl_c_in_child
        signal.signal(signal.SIGTERM, lambda *a: print("handler ran", flush=True))
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        os.kill(os.getpid(), signal.SIGTERM)
        ignore_ctrl_c_in_child()
        print("survived", flush=True)
    """)
    child = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert child.returncode == -signal.SIGTERM and child.stdout == "", (child.returncode, child.stdout, child.stderr)
