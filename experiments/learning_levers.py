"""The source-model levers (issue 11 item 3): learning curve, one row per lever, the selection
of the shipped configuration, and the shipped model with its data card.

    python experiments/learning_levers.py --pool DIR [DIR ...] --val DIR --test DIR \\
        --out docs/results/source_model [--ship source_rope]

* ``--pool``: the training pool (source-scene folders); ``--val``: a source folder of another
  collection seed (selection and the calibration of gamma / d_max); ``--test``: a source folder of
  a third seed that nothing trains or selects on (the numbers that are reported).
* Learning curve: the default model (``DynamicsConfig()``, MLP 512x512, centroid frame) on the
  first 1/8, 1/4, 1/2 and all of the pool's trajectories (nested, in a seeded shuffled order).
* Levers (PRE-REGISTERED, committed before the run on the real data; every row trains on the
  whole pool with the same epochs, batch 64, Adam 1e-3, seed 0, one torch thread):

  ====================  ===========================================================
  default               MLP 512x512, centroid frame (= the curve's last point)
  yaw_aug               + random rotation about the vertical axis (augmentation)
  gripper_frame         gripper frame: exact yaw / translation equivariance
  gripper_mirror        gripper frame + left/right mirror augmentation
  gripper_mirror_h3     gripper frame + mirror + training horizon 3
  conv1d                dilated 1-D conv over the 25 points (32 channels, 4 layers),
                        gripper frame + mirror; ONLY IF THE MLP PLATEAUS: run when the
                        default's validation mean improves by less than 10% from half
                        the pool to the whole pool (else reported as not run)
  ====================  ===========================================================

  Every row uses the same number of epochs E (``--epochs``), chosen from the pool size and the
  machine load before the run so that the whole run fits about 20 minutes; E is in the results.

* SELECTION RULE (pre-registered): the configuration with the lowest mean one-step error on the
  validation seed among those whose batch-1024 one-thread throughput is >= 100,000 transitions/s
  or, when the machine is loaded, >= 0.75 x the default's throughput measured in the same pass
  (so that load alone cannot exclude the default or a same-size model); ties within 1% of the
  mean error go to fewer FLOPs per transition. Throughput: best of 3 half-second repetitions,
  measured for every row one after the other after all training has finished. Its test-seed numbers are the reported ones. Nothing else is tuned on the
  validation seed; the last epoch always counts.
* ``--ship NAME``: pre-trains the selected configuration with the exact command
  ``focus-drake pretrain --data POOL --calibration-data VAL ...`` (in process), checks that its
  weights equal the lever run's bit for bit, and writes ``models/pretrained/NAME.pt`` and the data
  card ``NAME.md``. ``--domain-defaults water`` ships a water model instead (no levers: the
  watering experiments' 128x128x128 MLP; ``--levers default``).

Writes ``OUT/results.json``, ``OUT/learning_curve.png``, ``OUT/README.md`` (table + regenerate
command) and prints the table. Train niced: ``nice -n 10``; one torch thread throughout.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from focus_drake.data import atomic_write_bytes, atomic_write_json, package_versions, read_manifest  # noqa: E402
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel  # noqa: E402
from focus_drake.learning.rollouts import usable_mask  # noqa: E402
from focus_drake.learning.trainer import (  # noqa: E402
    one_step_errors, pretrain, pretrain_config, torch_threads,
)
from focus_drake.learning.workflow import calibrate_model, dataset_domain, load_folders, pretrain_from_folders  # noqa: E402

# name -> (DynamicsConfig kwargs, TrainConfig kwargs, command-line flags of focus-drake pretrain)
LEVERS = {
    "default": ({}, {}, []),
    "yaw_aug": ({}, {"augment_yaw": True}, ["--augment-yaw"]),
    "gripper_frame": ({"frame": "gripper"}, {}, ["--frame", "gripper"]),
    "gripper_mirror": ({"frame": "gripper"}, {"augment_mirror": True}, ["--frame", "gripper", "--augment-mirror"]),
    "gripper_mirror_h3": ({"frame": "gripper"}, {"augment_mirror": True, "horizon": 3},
                          ["--frame", "gripper", "--augment-mirror", "--horizon", "3"]),
    "conv1d": ({"architecture": "conv1d", "frame": "gripper", "conv_channels": 32}, {"augment_mirror": True},
               ["--architecture", "conv1d", "--frame", "gripper", "--augment-mirror", "--conv-channels", "32"]),
}
DESCRIPTION = {
    "default": "as today: MLP, centroid frame",
    "yaw_aug": "+ random yaw rotation (augmentation)",
    "gripper_frame": "gripper frame (exact yaw/translation equivariance)",
    "gripper_mirror": "gripper frame + mirror augmentation",
    "gripper_mirror_h3": "gripper frame + mirror + horizon 3",
    "conv1d": "1-D conv over the points (32 ch, 4 layers), gripper frame + mirror",
}
CURVE_FRACTIONS = (0.125, 0.25, 0.5, 1.0)
MIN_THROUGHPUT = 100_000.0
RELATIVE_THROUGHPUT = 0.75
PLATEAU_GAIN = 0.10


def stats(e: np.ndarray) -> dict:
    return {"mean": float(e.mean()), "median": float(np.median(e)), "p97": float(np.percentile(e, 97)),
            "n": int(e.size)}


def throughput(model: DynamicsModel, states: np.ndarray, actions: np.ndarray, batch: int,
               seconds: float = 0.5, repeats: int = 3) -> float:
    """Transitions per second of ``model.predict`` at ``batch`` on one torch thread (best of
    ``repeats`` timings of ``seconds`` each: the least load-affected estimate)."""
    idx = np.resize(np.arange(len(states)), batch)
    s, a = states[idx], actions[idx]
    best = 0.0
    with torch_threads(1):
        model.predict(s, a)  # warm-up
        for _ in range(repeats):
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                model.predict(s, a)
                n += 1
            best = max(best, n * batch / (time.perf_counter() - t0))
    return best


def load_avg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def subset_trajectories(transitions, fraction: float, seed: int = 0):
    ids = np.unique(transitions.trajectory)
    order = np.random.default_rng(seed).permutation(ids)
    keep = order[:max(1, int(round(fraction * len(ids))))]
    return transitions.subset(np.isin(transitions.trajectory, keep)), int(len(keep))


def evaluate(model, val, test, row: dict, speed: bool = True) -> dict:
    ev, _ = one_step_errors(model, val)
    et, _ = one_step_errors(model, test)
    row["val"] = stats(ev)
    row["test"] = stats(et)
    row["flops_per_transition"] = int(model.flops_per_transition())
    if speed:
        measure_speed(model, val, row)
    return row


def measure_speed(model, val, row: dict) -> dict:
    row["throughput_batch_64"] = throughput(model, val.states, val.actions, 64)
    row["throughput_batch_1024"] = throughput(model, val.states, val.actions, 1024)
    row["load_average"] = load_avg()
    return row


def snapshot_prefix(src: Path, dst: Path) -> Path:
    """Link the contiguous prefix traj 0..N-1 of a folder that is still being collected into
    ``dst`` (with a manifest saying so), so that every run of this script sees the same data.
    Trajectory k of a collection depends only on (seed, k), so the prefix equals a collection of
    N trajectories with the same seed."""
    import os
    import re

    src, dst = Path(src), Path(dst)
    have = {int(m.group(1)) for p in src.iterdir() if (m := re.match(r"traj_(\d+)\.npz$", p.name))}
    n = 0
    while n in have:
        n += 1
    if n == 0:
        raise SystemExit(f"{src}: no finished trajectories yet")
    if dst.exists():
        raise SystemExit(f"{dst} exists: choose another --snapshot-pool folder")
    dst.mkdir(parents=True)
    for k in range(n):
        os.symlink((src / f"traj_{k:06d}.npz").resolve(), dst / f"traj_{k:06d}.npz")
    manifest = read_manifest(src)
    manifest.update(trajectories=n, requested_trajectories=n, transitions=None, complete=True,
                    snapshot_of=str(src), snapshot_time=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()))
    from focus_drake.data import load_transitions

    manifest["transitions"] = int(len(load_transitions(dst)))
    atomic_write_json(dst / "manifest.json", manifest)
    print(f"snapshot: the first {n} trajectories of {src} -> {dst} ({manifest['transitions']} transitions)",
          flush=True)
    return dst


def job(kind, name, fraction, pool_dirs, val_dir, test_dir, hidden, epochs, out) -> dict:
    """One training run (in a worker process or in-process): a curve point or a lever row.
    Evaluated on the val and test seeds; throughput is measured later, sequentially."""
    torch.set_num_threads(1)
    from focus_drake.domains.base import get_domain

    domain = get_domain(dataset_domain([Path(d) for d in pool_dirs]))
    val = load_folders([val_dir])
    test = load_folders([test_dir])
    val, test = val.subset(usable_mask(val)), test.subset(usable_mask(test))
    t0 = time.perf_counter()
    if kind == "curve":
        pool = load_folders([Path(d) for d in pool_dirs])
        train, n_traj = subset_trajectories(pool, fraction)
        torch.manual_seed(0)
        np.random.seed(0)
        model = DynamicsModel(domain, DynamicsConfig(**hidden))
        pretrain(model, train, domain, pretrain_config(epochs=epochs, seed=0))
        row = {"fraction": fraction, "trajectories": n_traj, "train_transitions": int(usable_mask(train).sum())}
    else:
        dyn_kw, train_kw, _ = LEVERS[name]
        ckpt = Path(out) / "checkpoints" / f"{name}.pt"
        model, _ = pretrain_from_folders([Path(d) for d in pool_dirs], ckpt,
                                         pretrain_config(epochs=epochs, seed=0, **train_kw),
                                         DynamicsConfig(**{**hidden, **dyn_kw}), calibration_data=[val_dir],
                                         split_seed=0, progress=False)
        pool_n = load_folders([Path(d) for d in pool_dirs])
        row = {"fraction": 1.0, "trajectories": int(len(np.unique(pool_n.trajectory))),
               "train_transitions": int(usable_mask(pool_n).sum()), "checkpoint": str(ckpt),
               "dynamics_config": model.config.to_dict(), "train_overrides": train_kw,
               "thresholds": model.thresholds}
    row["train_seconds"] = time.perf_counter() - t0
    row = evaluate(model, val, test, row, speed=False)
    print(f"{kind} {name or fraction}: {row['train_transitions']} transitions, val mean {row['val']['mean']:.4f} "
          f"p97 {row['val']['p97']:.4f} | test mean {row['test']['mean']:.4f} p97 {row['test']['p97']:.4f} "
          f"({row['train_seconds']:.0f} s, load {load_avg()})", flush=True)
    return row


def plot_curve(curve: list, path: Path, unit: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["train_transitions"] for r in curve]
    fig, ax = plt.subplots(figsize=(6, 4))
    for split, style in (("val", "o-"), ("test", "s--")):
        ax.plot(n, [r[split]["mean"] for r in curve], style, label=f"mean, {split} seed")
        ax.plot(n, [r[split]["p97"] for r in curve], style, alpha=0.5, label=f"p97, {split} seed")
    ax.axhline(0.03, color="C2", ls=":", lw=1, label="target mean 0.03")
    ax.axhline(0.08, color="C3", ls=":", lw=1, label="target p97 0.08 (= gamma)")
    ax.set_xscale("log")
    ax.set_xlabel("training transitions")
    ax.set_ylabel(f"held-out one-step error ({unit})")
    ax.set_title("Learning curve of the default source model")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def select(rows: dict) -> tuple[str, str]:
    """The pre-registered rule (module docstring): (name, the reason in words)."""
    base = rows["default"]["throughput_batch_1024"]
    bar = min(MIN_THROUGHPUT, RELATIVE_THROUGHPUT * base)
    eligible = {k: r for k, r in rows.items() if r["throughput_batch_1024"] >= bar}
    best = min(r["val"]["mean"] for r in eligible.values())
    close = [k for k, r in eligible.items() if r["val"]["mean"] <= 1.01 * best]
    name = min(close, key=lambda k: rows[k]["flops_per_transition"])
    excluded = sorted(set(rows) - set(eligible))
    return name, (f"lowest validation-seed mean among configurations with batch-1024 one-thread "
                  f"throughput >= {bar:,.0f}/s (min of 100,000 and {RELATIVE_THROUGHPUT:g} x the default's {base:,.0f}/s)"
                  f"; excluded for speed: {excluded or 'none'}; within 1% of the best: {close}")


def pretrain_command(pool, val, flags, epochs, out) -> list[str]:
    return (["focus-drake", "pretrain", "--data", *map(str, pool), "--calibration-data", str(val),
             "--epochs", str(epochs), "--seed", "0", "--out", str(out)] + list(flags))


def collect_command(folder) -> str:
    m = read_manifest(folder)
    if "scenario" not in m:
        return f"(no manifest record of how {folder} was collected)"
    return (f"focus-drake collect --scenario {m.get('scenario_name', m['scenario'])} --trajectories "
            f"{m.get('requested_trajectories', m.get('trajectories'))} --seed {m.get('seed')} "
            f"--actions {m.get('actions_per_trajectory')} --out {folder}")


def ship(name, pool, val, test, lever, dyn_kw, train_kw, flags, epochs, reference, out_dir, domain,
         ship_dir=None) -> dict:
    """Pre-train with the CLI command, compare with the lever run bit for bit, write model + card."""
    from focus_drake.cli import main
    from focus_drake.learning.checkpoint import load_dynamics

    target = Path(ship_dir or REPO / "models" / "pretrained") / f"{name}.pt"
    cmd = pretrain_command(pool, val, flags + ["--no-progress"], epochs, target)
    t0 = time.perf_counter()
    with torch_threads(1):
        code = main(cmd[1:])
    if code != 0:
        raise SystemExit(f"pretrain failed ({code})")
    seconds = time.perf_counter() - t0
    model = load_dynamics(target)
    same = None
    if reference is not None:
        a = torch.load(reference, weights_only=True)["state_dict"]
        b = torch.load(target, weights_only=True)["state_dict"]
        same = a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    vt = load_folders([val])
    tt = load_folders([test])
    row = evaluate(model, vt.subset(usable_mask(vt)), tt.subset(usable_mask(tt)), {})
    t = model.thresholds
    shown = pretrain_command(pool, val, flags, epochs, f"models/pretrained/{name}.pt")
    card = data_card(name, model, row, t, pool, val, test, shown, lever, epochs, seconds, same, domain)
    atomic_write_bytes(target.with_suffix(".md"), card.encode())
    return {"checkpoint": str(target), "bit_for_bit_equal_to_lever_run": same,
            "seconds": seconds, **row, "thresholds": t}


def data_card(name, model, row, t, pool, val, test, cmd, lever, epochs, seconds, same, domain) -> str:
    unit = domain.error_unit or "(unitless)"
    pool_m = [read_manifest(p) for p in pool]
    cfg = model.config.to_dict()
    lines = [
        f"# Data card: {name}",
        "",
        f"Source dynamics model of the **{domain.name}** domain, loaded by name: "
        f"`--pretrained {name}` / `--model {name}` (`models/pretrained/{name}.pt`).",
        "",
        "| field | value |", "| --- | --- |",
        f"| scenario | {', '.join(sorted({m.get('scenario_name', m.get('scenario', '?')) for m in pool_m}))} |",
        f"| training data | {', '.join(map(str, pool))}: {sum(m.get('trajectories', 0) for m in pool_m)} "
        f"trajectories, {sum(m.get('transitions', 0) for m in pool_m)} transitions, collection seeds "
        f"{[m.get('seed') for m in pool_m]}"
        + "".join(f" (the first {m['trajectories']} trajectories of {m['snapshot_of']}, still being collected at "
                  f"{m['snapshot_time']})" for m in pool_m if m.get("snapshot_of")) + " |",
        f"| calibration / selection data | {val} (seed {read_manifest(val).get('seed')}, "
        f"{read_manifest(val).get('transitions')} transitions) |",
        f"| test data (no training, no selection) | {test} (seed {read_manifest(test).get('seed')}, "
        f"{read_manifest(test).get('transitions')} transitions) |",
        f"| configuration | lever `{lever}`: {DESCRIPTION.get(lever, lever)} |",
        f"| architecture | {arch(cfg)}, activation {cfg['activation']}, frame {cfg['frame']}"
        f"{', absolute inputs' if cfg['absolute_inputs'] else ''} |",
        f"| training | {epochs} epochs, batch 64, Adam 1e-3, grad clip 0.01, seed 0, one torch thread "
        f"({seconds:.0f} s at load {row['load_average']}) |",
        f"| held-out error, validation seed | mean {row['val']['mean']:.4f}, median {row['val']['median']:.4f}, "
        f"p97 {row['val']['p97']:.4f} {unit} (n = {row['val']['n']}) |",
        f"| held-out error, test seed | mean {row['test']['mean']:.4f}, median {row['test']['median']:.4f}, "
        f"p97 {row['test']['p97']:.4f} {unit} (n = {row['test']['n']}) |",
        f"| calibrated gamma | {t['gamma']:.4f} (p{t['percentile']:g} of {t['heldout_transitions']} "
        f"held-out transitions of the validation seed) |",
        f"| calibrated d_max | {t['d_max']:.4f} (gamma x {t['d_max_ratio']:g}, the original's ratio; it is "
        f"p{t['d_max_percentile']:.0f} of the held-out error) |",
        f"| FLOPs / transition | {row['flops_per_transition'] / 1e6:.2f} M |",
        f"| throughput, one thread | batch 64: {row['throughput_batch_64']:,.0f}/s; batch 1024: "
        f"{row['throughput_batch_1024']:,.0f}/s (load {row['load_average']}) |",
        f"| bit for bit | {'two trainings (the lever run and the command below) gave identical weight tensors' if same else 'not checked' if same is None else 'DIFFERED from the lever run (see report)'} |",
        f"| versions | {json.dumps(package_versions())} |",
        "",
        "## Regenerate bit for bit",
        "",
        "```",
        *[collect_command(p) for p in pool],
        collect_command(val),
        collect_command(test),
        "OMP_NUM_THREADS=1 " + " ".join(shlex.quote(c) for c in cmd),
        "```",
        "",
        "Data collection is deterministic per seed (`focus-drake collect`, any number of workers); "
        "training runs on one torch thread and is seeded, so the same command gives the same weights "
        "(checked, see above) with the same package versions.",
        "",
    ]
    return "\n".join(lines)


def arch(cfg: dict) -> str:
    if cfg.get("architecture") == "conv1d":
        return f"conv1d {cfg['conv_channels']}x{cfg['conv_layers']}"
    return "MLP " + "x".join(map(str, cfg["hidden"]))


def table(rows: dict, unit: str) -> str:
    head = ("| lever | data | what changed | architecture | val mean | val p97 | test mean | test p97 | "
            "FLOPs/transition | throughput b64 / b1024 (1 thread) |\n"
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    out = [head]
    for k, r in rows.items():
        out.append(f"| {k} | {r['train_transitions']} | {DESCRIPTION.get(k, k)} | {arch(r['dynamics_config'])} | "
                   f"{r['val']['mean']:.4f} | "
                   f"{r['val']['p97']:.4f} | {r['test']['mean']:.4f} | {r['test']['p97']:.4f} | "
                   f"{r['flops_per_transition'] / 1e6:.2f} M | {r['throughput_batch_64']:,.0f} / "
                   f"{r['throughput_batch_1024']:,.0f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pool", nargs="+", required=True, help="training pool folder(s)")
    p.add_argument("--val", required=True, help="validation-seed folder (selection, calibration)")
    p.add_argument("--test", required=True, help="test-seed folder (reported, never trained or selected on)")
    p.add_argument("--out", default=str(REPO / "docs" / "results" / "source_model"))
    p.add_argument("--epochs", type=int, default=30, help="epochs of every run (default 30)")
    p.add_argument("--levers", nargs="+", default=list(LEVERS), help=f"rows (default all: {list(LEVERS)})")
    p.add_argument("--no-curve", action="store_true", help="skip the learning curve")
    p.add_argument("--ship", default=None, help="also pre-train and write models/pretrained/NAME.pt + card")
    p.add_argument("--hidden", default=None, help="hidden sizes of every MLP row (water: 128,128,128)")
    p.add_argument("--snapshot-pool", default=None,
                   help="the single --pool folder is still being collected: link its finished prefix "
                        "traj 0..N-1 into this new folder and use that as the pool")
    p.add_argument("--force-conv", action="store_true", help="run conv1d even if the MLP did not plateau")
    p.add_argument("--ship-dir", default=None, help="folder for --ship (default models/pretrained)")
    p.add_argument("--workers", type=int, default=1,
                   help="training processes, one torch thread each (default 1; 2 on an otherwise idle machine)")
    args = p.parse_args(argv)

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.snapshot_pool:
        if len(args.pool) != 1:
            raise SystemExit("--snapshot-pool needs exactly one --pool folder")
        args.pool = [str(snapshot_prefix(Path(args.pool[0]), Path(args.snapshot_pool)))]
    pool_dirs = [Path(d) for d in args.pool]
    from focus_drake.domains.base import get_domain

    domain = get_domain(dataset_domain(pool_dirs + [Path(args.val), Path(args.test)]))
    pool = load_folders(pool_dirs)
    val = load_folders([args.val])
    test = load_folders([args.test])
    val, test = val.subset(usable_mask(val)), test.subset(usable_mask(test))
    hidden = {} if args.hidden is None else {"hidden": tuple(int(h) for h in args.hidden.split(","))}
    hidden_flags = [] if args.hidden is None else ["--hidden", args.hidden]
    t_start = time.time()
    print(f"pool {len(pool)} transitions ({len(np.unique(pool.trajectory))} trajectories), val {len(val)}, "
          f"test {len(test)}; load {load_avg()}", flush=True)

    conditional = [n for n in args.levers if n == "conv1d"] if not args.no_curve and not args.force_conv else []
    first = [n for n in args.levers if n not in conditional]
    jobs = [("lever", name, 1.0) for name in first]
    if not args.no_curve:
        jobs += [("curve", None, f) for f in CURVE_FRACTIONS[:-1]]
    common = ([str(d) for d in pool_dirs], args.val, args.test, hidden, args.epochs, str(out))
    results_by_job = {}

    def run_jobs(todo):
        if args.workers > 1 and len(todo) > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
                futures = {ex.submit(job, kind, name, f, *common): (kind, name, f) for kind, name, f in todo}
                for fut, key in futures.items():
                    results_by_job[key] = fut.result()
        else:
            for kind, name, f in todo:
                results_by_job[(kind, name, f)] = job(kind, name, f, *common)

    run_jobs(jobs)
    not_run = {}
    if conditional:
        half = results_by_job[("curve", None, 0.5)]["val"]["mean"]
        full = results_by_job[("lever", "default", 1.0)]["val"]["mean"]
        gain = (half - full) / half
        if gain < PLATEAU_GAIN:
            print(f"the default improved {gain:.1%} from half to the whole pool (< {PLATEAU_GAIN:.0%}): "
                  "plateau, running conv1d", flush=True)
            run_jobs([("lever", "conv1d", 1.0)])
        else:
            not_run["conv1d"] = (f"not run: the default MLP did not plateau ({gain:.1%} lower validation "
                                 f"mean from half to the whole pool, >= {PLATEAU_GAIN:.0%})")
            print(not_run["conv1d"], flush=True)
    requested = list(args.levers)
    args.levers = [n for n in args.levers if n not in not_run]
    rows = {name: results_by_job[("lever", name, 1.0)] for name in args.levers}
    checkpoints = {name: Path(r["checkpoint"]) for name, r in rows.items()}
    # throughput: after all training, one row after the other, in this process
    from focus_drake.learning.checkpoint import load_dynamics

    print(f"measuring throughput (load {load_avg()})", flush=True)
    for name, r in rows.items():
        measure_speed(load_dynamics(checkpoints[name]), val, r)
    curve = [results_by_job[("curve", None, f)] for f in CURVE_FRACTIONS[:-1]] if not args.no_curve else []
    if curve and "default" in rows:
        curve.append(rows["default"])

    chosen, reason = select(rows) if "default" in rows else (args.levers[0], "only row")
    results = {
        "pool": [str(p) for p in pool_dirs], "val": args.val, "test": args.test, "epochs": args.epochs,
        "domain": domain.name, "selection_rule": reason, "chosen": chosen,
        "targets": {"mean": 0.03, "p97": 0.08},
        "chosen_test": rows[chosen]["test"], "curve": curve, "levers": rows, "not_run": not_run,
        "seconds": time.time() - t_start, "load_average_end": load_avg(), "versions": package_versions(),
    }
    if args.ship:
        dyn_kw, train_kw, flags = LEVERS[chosen]
        results["shipped"] = ship(args.ship, pool_dirs, Path(args.val), Path(args.test), chosen, dyn_kw,
                                  train_kw, hidden_flags + flags, args.epochs, checkpoints[chosen], out, domain,
                                  ship_dir=args.ship_dir)
    if curve:
        plot_curve(curve, out / "learning_curve.png", domain.error_unit or "unitless")
    atomic_write_json(out / "results.json", results)
    tab = table(rows, domain.error_unit)
    cmd = " ".join(["OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python experiments/learning_levers.py", "--pool", *args.pool,
                    "--val", args.val, "--test", args.test, "--out", str(args.out), "--epochs", str(args.epochs)]
                   + (["--ship", args.ship] if args.ship else []) + (["--hidden", args.hidden] if args.hidden else [])
                   + (["--levers", *requested] if requested != list(LEVERS) else [])
                   + (["--force-conv"] if args.force_conv else [])
                   + (["--no-curve"] if args.no_curve else []))
    curve_txt = "\n".join(f"| {r['train_transitions']} | {r['val']['mean']:.4f} | {r['val']['p97']:.4f} | "
                          f"{r['test']['mean']:.4f} | {r['test']['p97']:.4f} |" for r in curve)
    readme = "\n".join([
        f"# Source model levers ({domain.name})", "",
        f"Pool {results['pool']}, validation seed folder {args.val}, test seed folder {args.test}; "
        f"{args.epochs} epochs per run, batch 64, one torch thread; {results['seconds'] / 60:.1f} min in all "
        f"(load at the end {results['load_average_end']}).", "",
        "## Learning curve (default model)", "",
        "| training transitions | val mean | val p97 | test mean | test p97 |", "| --- | --- | --- | --- | --- |",
        curve_txt, "", "![learning curve](learning_curve.png)", "",
        "## Levers (whole pool)", "", tab, "",
        *[f"`{k}`: {v}" for k, v in not_run.items()], "",
        f"**Chosen: `{chosen}`** by the pre-registered rule: {reason}.", "",
        f"Test seed: mean {rows[chosen]['test']['mean']:.4f}, p97 {rows[chosen]['test']['p97']:.4f} "
        f"(targets: mean <= 0.03, p97 <= 0.08).", "",
        "Regenerate:", "", "```", cmd, "```", "",
    ])
    atomic_write_bytes(out / "README.md", readme.encode())
    print()
    print(tab)
    print(f"\nchosen: {chosen} ({reason})")
    print(f"wrote {out}/results.json, README.md, learning_curve.png in {results['seconds'] / 60:.1f} min")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
