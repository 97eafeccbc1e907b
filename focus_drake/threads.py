"""The thread policy: how many torch (OpenMP) threads each focus-drake process uses.

One helper, :func:`use_thread_policy`, that every entry point calls (the CLI, the online
loop and its episode workers, fine-tuning, collection workers, sweeps, benchmarks). The policy
and the measurements behind it are in docs/threads.md:

* every process uses ONE torch thread by default (planner, episode workers, sweep runs,
  fine-tuning, and single-process inference too);
* ``FOCUS_DRAKE_TORCH_THREADS=N`` overrides the default for a process and the processes it
  starts (for a dedicated many-core machine running a single large-batch job);
* ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` are set to the same number so that spawned child
  processes start with it before torch is even imported.

Why: on a shared machine OpenMP's threads spin waiting for a busy core, and torch's default
(one thread per core) made batch-1024 inference 6x and batch-1 inference 39x slower than one
thread whenever the other core was busy (issue #12, benchmarks/learning_speed.py).
"""

from __future__ import annotations

import os
import sys

ENV_VAR = "FOCUS_DRAKE_TORCH_THREADS"
DEFAULT_THREADS = 1


def policy_threads() -> int:
    """The thread count of the policy: ``$FOCUS_DRAKE_TORCH_THREADS`` if set, else 1."""
    text = os.environ.get(ENV_VAR, "").strip()
    if not text:
        return DEFAULT_THREADS
    try:
        n = int(text)
    except ValueError:
        raise ValueError(f"{ENV_VAR}={text!r} is not a whole number of threads") from None
    if n < 1:
        raise ValueError(f"{ENV_VAR}={text!r}: need at least 1 thread")
    return n


def use_thread_policy(threads: int | None = None) -> int:
    """Apply the policy to this process (and, through the environment, to the processes it
    spawns later): ``threads`` if given (> 0), else :func:`policy_threads`. Returns the number.

    Cheap to call again. For one thread it does not import torch: ``OMP_NUM_THREADS`` /
    ``MKL_NUM_THREADS`` are set first, and torch takes them when this process (or a child)
    imports it, so a process that never needs torch (``collect`` and its workers) never pays its
    import (2.3 s here, idle; benchmarks/startup.py). A torch already imported is set directly, and so
    is any other number (torch caps the variables at the machine's cores, an override need not)."""
    n = int(threads) if threads else policy_threads()
    if n < 1:
        raise ValueError(f"use_thread_policy: need at least 1 thread, got {threads}")
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)
    torch = sys.modules.get("torch")
    if torch is None and n != 1:
        try:
            import torch
        except ImportError:  # the planning core runs without torch
            return n
    if torch is not None and torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n
