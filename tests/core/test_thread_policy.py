"""The thread policy (focus_drake/threads.py, docs/threads.md): one torch thread per process by
default, FOCUS_DRAKE_TORCH_THREADS to override, and without importing torch itself. Each case
runs in a fresh interpreter (this one imported torch long ago) with the thread variables unset."""

import os
import subprocess
import sys

import pytest


def fresh(code: str, **env) -> str:
    base = {k: v for k, v in os.environ.items()
            if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "FOCUS_DRAKE_TORCH_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**base, **env},
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip()


def test_the_policy_does_not_import_torch_and_torch_takes_it_when_imported():
    # One thread: the variables, which torch takes when it is imported. An override (3, more
    # than this machine's cores, which the variables could not give) sets torch itself.
    code = ("import os, sys\n"
            "from focus_drake.threads import use_thread_policy\n"
            "n = use_thread_policy()\n"
            "print(n, 'torch' in sys.modules, os.environ['OMP_NUM_THREADS'], os.environ['MKL_NUM_THREADS'])\n"
            "import torch\n"
            "print(torch.get_num_threads())")
    assert fresh(code).splitlines() == ["1 False 1 1", "1"]
    assert fresh(code, FOCUS_DRAKE_TORCH_THREADS="3").splitlines() == ["3 True 3 3", "3"]


def test_a_torch_imported_first_is_set_and_the_override_is_read():
    out = fresh("import torch\n"
                "from focus_drake.threads import use_thread_policy\n"
                "print(use_thread_policy(), torch.get_num_threads())\n"
                "print(use_thread_policy(2), torch.get_num_threads())")
    assert out.splitlines() == ["1 1", "2 2"], out
    out = fresh("from focus_drake.threads import use_thread_policy\n"
                "import torch\n"
                "print(use_thread_policy(), torch.get_num_threads())", FOCUS_DRAKE_TORCH_THREADS="2")
    assert out == "2 2", out


@pytest.mark.parametrize("bad, words", [("two", "not a whole number"), ("0", "at least 1")])
def test_a_bad_override_is_one_line_naming_the_variable(bad, words, monkeypatch):
    from focus_drake.threads import use_thread_policy

    monkeypatch.setenv("FOCUS_DRAKE_TORCH_THREADS", bad)
    with pytest.raises(ValueError, match=f"FOCUS_DRAKE_TORCH_THREADS={bad!r}.*{words}"):
        use_thread_policy()
