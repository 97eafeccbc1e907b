"""Speed of the dynamics model: fine-tuning time and batched inference throughput.

    .venv/bin/python benchmarks/learning_speed.py [--hidden 512,512] [--compare 1024,1024]

Fine-tuning: FOCUS on 6288 synthetic transitions of the rope's shape (81-D state, 6-D action;
speed does not depend on the values) for 20 epochs at batch 32 (3930 optimiser steps), with the
library's fine-tuning defaults (including its training thread count). Inference: the batched
numpy ``DynamicsModel.predict`` at batch 1, 64 and 1024 (transitions/s, best of several
repeats, each timed for about a second).

Prints, after the details, ``finetune_seconds N``, ``throughput_batch_1 N``,
``throughput_batch_64 N``, ``throughput_batch_1024 N`` and ``gflops_batch_1024 N`` (effective
GFLOP/s of the default model at batch 1024) for the default model; with ``--compare`` also the
other model's batch-1024 throughput and fine-tuning seconds per step, measured in the same run,
and the ratios; inference on one thread and fine-tuning on two threads are measured too. The
machine is shared: the load average is printed next to the figures (on a busy machine a
second OpenMP thread can make small-batch work many times slower).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def synthetic_transitions(n: int, domain, seed: int = 0):
    from focus_drake.data import trajectories_to_transitions

    rng = np.random.default_rng(seed)
    steps = 100
    trajs = []
    for _ in range(int(np.ceil(n / steps))):
        s = rng.normal(0, 0.2, size=(steps + 1, domain.state_dim))
        a = s[:-1, domain.rope_dim:] + rng.uniform(-0.1, 0.1, size=(steps, 6))
        trajs.append({"states": s, "actions": a, "contact": rng.random(steps) < 0.4})
    tr = trajectories_to_transitions(trajs)
    return tr.subset(np.arange(n))


def throughput(model, batch: int, seconds: float = 1.0, repeats: int = 3) -> float:
    rng = np.random.default_rng(batch)
    s = rng.normal(size=(batch, model.domain.state_dim))
    a = rng.normal(size=(batch, model.domain.action_dim))
    if batch == 1:
        s, a = s[0], a[0]
    for _ in range(5):
        model.predict(s, a)
    best = 0.0
    for _ in range(repeats):
        n, t0 = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < seconds:
            model.predict(s, a)
            n += 1
        best = max(best, n * batch / elapsed)
    return best


def finetune_seconds(model, transitions, epochs: int, **overrides) -> tuple[float, int]:
    from focus_drake.learning.thresholds import model_gamma
    from focus_drake.learning.trainer import fine_tune, finetune_config

    # gamma resolved here: the checkpoint's calibrated value, else the domain's
    cfg = finetune_config(epochs=epochs, **{"gamma": model_gamma(model, model.domain), **overrides})
    _, history = fine_tune(model, transitions, "focus", model.domain, cfg, in_place=False)
    return history.seconds, history.steps


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hidden", default=None, help="hidden sizes of the benchmarked model (default: library default)")
    p.add_argument("--compare", default="1024,1024",
                   help="a second model measured in the same run ('' for none; default 1024,1024)")
    p.add_argument("--transitions", type=int, default=6288)
    p.add_argument("--epochs", type=int, default=20)
    args = p.parse_args()

    import torch

    from focus_drake.domains.base import get_domain
    from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel, parse_hidden
    from focus_drake.learning.trainer import finetune_config

    torch.manual_seed(0)
    domain = get_domain("rope")
    data = synthetic_transitions(args.transitions, domain)
    cfg = DynamicsConfig() if args.hidden is None else DynamicsConfig(hidden=parse_hidden(args.hidden))
    model = DynamicsModel(domain, cfg)
    model.fit_normalizers(data.states, data.actions, data.next_states)
    model.eval()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} intra-op threads for inference, "
          f"fine-tuning threads: {finetune_config().threads or torch.get_num_threads()}; "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"default model hidden {list(cfg.hidden)}: {model.flops_per_transition() / 1e6:.2f} MFLOP per transition")

    tput = {b: throughput(model, b) for b in (1, 64, 1024)}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    tput_1_thread = {b: throughput(model, b) for b in (1, 1024)}
    torch.set_num_threads(threads)
    print(f"inference on 1 thread (same run): {tput_1_thread[1]:.0f}/s at batch 1, "
          f"{tput_1_thread[1024]:.0f}/s at batch 1024")
    seconds, steps = finetune_seconds(model, data, args.epochs)
    gflops = tput[1024] * model.flops_per_transition() / 1e9
    print(f"fine-tuning: {len(data)} transitions x {args.epochs} epochs = {steps} steps in {seconds:.1f} s "
          f"({1000 * seconds / steps:.2f} ms/step)")

    other_lines = []
    if args.compare:
        other = DynamicsModel(domain, DynamicsConfig(hidden=parse_hidden(args.compare)))
        other.fit_normalizers(data.states, data.actions, data.next_states)
        other.eval()
        t_other = throughput(other, 1024)
        probe = data.subset(np.arange(min(len(data), 1600)))
        s_other, n_other = finetune_seconds(other, probe, 2)
        s_this, n_this = finetune_seconds(model, probe, 2)
        name = "x".join(str(h) for h in other.config.hidden)
        print(f"compare {name}: {other.flops_per_transition() / 1e6:.2f} MFLOP per transition, "
              f"{t_other:.0f} transitions/s at batch 1024 "
              f"({t_other * other.flops_per_transition() / 1e9:.1f} GFLOP/s); fine-tuning "
              f"{1000 * s_other / n_other:.2f} ms/step vs {1000 * s_this / n_this:.2f} ms/step")
        other_lines = [
            f"throughput_batch_1024_{name} {t_other:.0f}",
            f"throughput_ratio_default_vs_{name} {tput[1024] / t_other:.2f}",
            f"finetune_step_ratio_{name}_vs_default {(s_other / n_other) / (s_this / n_this):.2f}",
        ]
    # two threads for fine-tuning, same run (the default uses one; see docs/learning.md)
    probe = data.subset(np.arange(min(len(data), 1600)))
    s1, n1 = finetune_seconds(model, probe, 2, threads=1)
    s2, n2 = finetune_seconds(model, probe, 2, threads=2)
    print(f"fine-tuning threads: 1 thread {1000 * s1 / n1:.2f} ms/step, 2 threads {1000 * s2 / n2:.2f} ms/step")

    print(f"finetune_seconds {seconds:.1f}")
    print(f"throughput_batch_1 {tput[1]:.0f}")
    print(f"throughput_batch_64 {tput[64]:.0f}")
    print(f"throughput_batch_1024 {tput[1024]:.0f}")
    print(f"gflops_batch_1024 {gflops:.1f}")
    print(f"finetune_2_threads_vs_1_thread_step_ratio {(s2 / n2) / (s1 / n1):.2f}")
    print(f"throughput_batch_1024_1_thread {tput_1_thread[1024]:.0f}")
    print(f"throughput_batch_1_1_thread {tput_1_thread[1]:.0f}")
    for line in other_lines:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
