"""Seconds of one online dynamics fine-tune, with the run's budget, at a given iteration.

    .venv/bin/python benchmarks/finetune_speed.py [--model source_rope] [--iterations 0,19]
        [--training trajectory] [--repeat 100] [--scale-repeat 10] [--method focus]
        [--backward manual|autograd|both] [--episode-lengths 30,90]

The data of iteration i are 10 (i + 1) synthetic episodes of the rope's shape (81-D state, 6-D
action; lengths uniform in 30..90 actions by default, ``--episode-lengths LO,HI`` otherwise: the
online episodes of the study's defaults are shorter, 9 transitions on average),
the same every run; their values follow a toy rope that moves with its grippers (speed does
not depend on them, but an open-loop rollout of random states could leave the model's range).
The fine-tune is the online loop's (``runs.online.finetune.dynamics_train_config``: epochs
int(2 + 0.25 i), the data repeated ``--repeat`` times, batch 32) on one torch thread.

``--scale-repeat R`` trains with R repeats instead and scales the training seconds by
repeat / R (the cost is linear in the number of passes); the per-epoch records (one
evaluation of the data each, ``finetune_record_seconds_itI``) are not scaled: a long
iteration 19 measured in a fraction of the time.

Prints per iteration ``finetune_seconds_itI`` (wall, scaled), ``finetune_measured_seconds_itI``,
``finetune_cpu_seconds_itI`` (the process's CPU seconds, scaled: on a shared machine the
figure closest to "one free core"),
``finetune_steps_itI`` (optimiser steps of the full budget), ``transitions_itI``, and
``finetune_minutes_20_iterations_estimate`` (all 20 fine-tunes of a 20 x 10 run: the seconds
per (transition x pass) of the largest measured iteration times each iteration's transitions x
repeat x epochs) and ``finetune_cpu_minutes_20_iterations_estimate`` (the same from CPU
seconds), then the load average (the machine is shared).

``--backward`` (trajectory training): ``manual``, the default, back-propagates through the
rollouts by hand (``focus_drake.learning.bptt``), ``autograd`` records the graph; ``both``
runs the two one after the other on the same data from the same model, reports the figures
above for ``manual`` and, per iteration, ``finetune_seconds_itI_autograd``,
``finetune_cpu_seconds_itI_autograd``, ``finetune_backward_speedup_itI`` (autograd's CPU
seconds over manual's, measured in the same run) and
``finetune_prediction_difference_{max,median}_itI`` (the distance, in the thresholds' unit,
between the two fine-tuned models' one-step predictions of the data: float rounding in the
gradients, which Adam amplifies where a gradient is near zero). Both modes are warmed up on
one episode first, so that neither pays the process's first-call costs.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")


def synthetic_episodes(n: int, seed: int = 0, points: int = 25, lengths=(30, 90)) -> list[dict]:
    """``n`` episodes of a toy rope (``points`` points between two grippers that follow the
    actions), ``lengths`` (lo, hi) actions each (uniform, inclusive)."""
    rng = np.random.default_rng(seed)
    alpha = np.linspace(0.0, 1.0, points)[:, None]
    out = []
    for _ in range(n):
        steps = int(rng.integers(lengths[0], lengths[1] + 1))
        left = rng.uniform([-0.2, 0.2, 0.9], [0.2, 0.3, 1.1])
        right = left + np.array([0.0, -0.5, 0.0])
        rope = (1 - alpha) * left + alpha * right
        rope[:, 2] -= 0.2 * np.sin(np.pi * alpha[:, 0])
        states, actions = [], []
        for _ in range(steps):
            states.append(np.concatenate([rope.ravel(), left, right]))
            d = rng.normal(size=(2, 3))
            d *= rng.uniform(0, 0.05, size=(2, 1)) / np.linalg.norm(d, axis=1, keepdims=True)
            rope = rope + 0.9 * ((1 - alpha) * d[0] + alpha * d[1])
            left, right = left + d[0], right + d[1]
            actions.append(np.concatenate([left, right]))
        states.append(np.concatenate([rope.ravel(), left, right]))
        out.append({"states": np.array(states), "actions": np.array(actions),
                    "contact": rng.random(steps) < 0.5})
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="source_rope")
    p.add_argument("--iterations", default="0,19")
    p.add_argument("--episodes-per-iteration", type=int, default=10)
    p.add_argument("--training", choices=("trajectory", "one_step"), default="trajectory")
    p.add_argument("--repeat", type=int, default=100)
    p.add_argument("--scale-repeat", type=int, default=None)
    p.add_argument("--method", default="focus", choices=("focus", "all_data", "low_initial_error"))
    p.add_argument("--window", type=int, default=100)
    p.add_argument("--backward", choices=("manual", "autograd", "both"), default="manual")
    p.add_argument("--episode-lengths", default="30,90", metavar="LO,HI")
    args = p.parse_args()
    try:
        lo, hi = (int(x) for x in args.episode_lengths.split(","))
        if not 1 <= lo <= hi:
            raise ValueError
    except ValueError:
        p.error(f"--episode-lengths: expected LO,HI with 1 <= LO <= HI, got '{args.episode_lengths}'")

    import torch

    from focus_drake.data import trajectories_to_transitions
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.trainer import fine_tune
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.paths import resolve_model_path
    from focus_drake.runs.online.finetune import dynamics_train_config

    from focus_drake.learning import trainer

    record_seconds = []
    epoch_record = trainer._epoch_record

    def timed_record(*a, **kw):
        t = time.perf_counter()
        try:
            return epoch_record(*a, **kw)
        finally:
            record_seconds.append(time.perf_counter() - t)

    trainer._epoch_record = timed_record  # looked up by name at every epoch
    torch.set_num_threads(1)
    model = load_dynamics(resolve_model_path(args.model), None)
    from focus_drake.learning import bptt

    if args.backward == "both" and not bptt.supports(model):
        print(f"finetune_speed: --backward both: {args.model} has no hand-written backward "
              f"(focus_drake.learning.bptt.supports: an MLP with ReLU in the gripper frame); "
              f"it trains with autograd either way", file=sys.stderr)
        return 2
    cfg = OnlineConfig(pretrained=args.model, dynamics_training=args.training,
                       dynamics_repeat=args.repeat, dynamics_trajectory_window=args.window,
                       episodes_per_iteration=args.episodes_per_iteration)
    iterations = [int(x) for x in args.iterations.split(",")]
    episodes = synthetic_episodes(args.episodes_per_iteration * (max(iterations) + 1), lengths=(lo, hi))
    print(f"model {args.model}: {model.extra_repr() if hasattr(model, 'extra_repr') else ''}", file=sys.stderr)
    per_pass = {}
    warm = trajectories_to_transitions(episodes[:1])
    for mode in (["manual", "autograd"] if args.backward == "both" else [args.backward]):
        tc = dynamics_train_config(cfg, 0, gamma=0.05)
        tc.repeat, tc.epochs, tc.trajectory_backward = 1, 1, mode
        fine_tune(model, warm, args.method, model.domain, tc, in_place=False)
    for it in iterations:
        n_ep = args.episodes_per_iteration * (it + 1)
        data = trajectories_to_transitions(episodes[:n_ep])
        tc = dynamics_train_config(cfg, it, gamma=0.05)
        full_steps = tc.epochs * math.ceil((n_ep if args.training == "trajectory" else len(data))
                                           * tc.repeat / tc.batch_size)
        scale = 1.0
        if args.scale_repeat:
            scale = tc.repeat / args.scale_repeat
            tc.repeat = args.scale_repeat
        modes = ["manual", "autograd"] if args.backward == "both" else [args.backward]
        results = {}
        for mode in modes:
            tc.trajectory_backward = mode
            record_seconds.clear()
            t0, c0 = time.perf_counter(), time.process_time()
            tuned, history = fine_tune(model, data, args.method, model.domain, tc, in_place=False)
            measured, cpu = time.perf_counter() - t0, time.process_time() - c0
            # the per-epoch records (one evaluation of the data each) do not scale with the
            # repeats: scale only the rest
            records = min(sum(record_seconds), measured)
            seconds = records + (measured - records) * scale
            cpu = cpu * seconds / measured
            results[mode] = (seconds, cpu, tuned, measured, records)
            print(f"iteration {it} ({history.trajectory_backward_used or 'one-step'}): {n_ep} episodes, "
                  f"{len(data)} transitions, {tc.epochs} epochs x {cfg.dynamics_repeat} repeats, "
                  f"{full_steps} steps; measured {measured:.1f} s with repeat {tc.repeat} "
                  f"({history.steps} steps)", file=sys.stderr)
        seconds, cpu, tuned, measured, records = results[modes[0]]
        per_pass[it] = (seconds / (len(data) * cfg.dynamics_repeat * tc.epochs),
                        cpu / (len(data) * cfg.dynamics_repeat * tc.epochs))
        print(f"finetune_seconds_it{it} {seconds:.1f}")
        print(f"finetune_measured_seconds_it{it} {measured:.1f}")
        print(f"finetune_cpu_seconds_it{it} {cpu:.1f}")
        print(f"finetune_record_seconds_it{it} {records:.1f}")
        print(f"finetune_steps_it{it} {full_steps}")
        print(f"transitions_it{it} {len(data)}")
        if len(modes) == 2:
            a_seconds, a_cpu, a_tuned, _, _ = results["autograd"]
            states, actions = data.states, data.actions
            gap = model.domain.distance(tuned.predict(states, actions), a_tuned.predict(states, actions))
            print(f"finetune_seconds_it{it}_autograd {a_seconds:.1f}")
            print(f"finetune_cpu_seconds_it{it}_autograd {a_cpu:.1f}")
            print(f"finetune_backward_speedup_it{it} {a_cpu / cpu:.2f}")
            print(f"finetune_prediction_difference_max_it{it} {float(gap.max()):.2e}")
            print(f"finetune_prediction_difference_median_it{it} {float(np.median(gap)):.2e}")
    mean_len = np.mean([len(e["actions"]) for e in episodes])
    passes = sum(args.episodes_per_iteration * (i + 1) * mean_len * cfg.dynamics_repeat
                 * cfg.dynamics_epochs_at(i) for i in range(20))
    wall_rate, cpu_rate = per_pass[max(per_pass)]
    print(f"finetune_minutes_20_iterations_estimate {wall_rate * passes / 60:.1f}")
    print(f"finetune_cpu_minutes_20_iterations_estimate {cpu_rate * passes / 60:.1f}")
    print(f"load_average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
