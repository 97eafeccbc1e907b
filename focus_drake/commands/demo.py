"""focus-drake demo: the whole FOCUS pipeline in miniature, printing where its outputs are.

It prints each stage as ``stage N of 4: ...`` (of 5 when it pre-trains):

1. the source dynamics model: by default the shipped pre-trained model of the scenario's domain
   (models/pretrained/source_rope.pt, or source_watering.pt for ``--scenario target_watering``;
   see their data cards), so the online part adapts a good source model; with ``--pretrain``
   (or when no shipped model is found) two stages instead: random-action source data collected
   in the domain's source scene (rope: floating grippers, free space; water: free-space pours),
   with an HTML replay, then a model pre-trained on it (loss curves),
2. a few FOCUS online iterations in the target scene (rope: dual-arm robot, engine bay, target
   rope; water: the shorter container, triple viscosity, a plant in the target),
3. evaluation of each iteration's frozen models and a Fig. 4-like figure,
4. an HTML replay of a final planned-and-executed episode (RRT tree, planned vs executed rope or
   container).

The online run starts from the domain's online defaults (focus_drake/<domain>/configs/online.yaml,
as ``focus-drake online``) with the demo's small budgets on top (``DEMO_BUDGET`` and the flags).
Every stage resumes: run it again and finished stages are reused (``--fresh`` starts over).

One demo per --out: its settings are recorded in ``<out>/demo.json`` before any work. Run again
in the same --out, the demo resumes only a demo of the same settings, except that a larger
``--iterations`` extends the online run (as ``online --resume --iterations``; the extended run
equals one started with the larger count) and ``--eval-episodes`` may change (evaluation keeps
each episode it ran); any other setting that differs (``--scenario``, ``--episodes``,
``--seed``, the source model, a smaller ``--iterations``) is refused before any work, in one
line naming it: give another ``--out`` or ``--fresh``.

``--fresh`` deletes only what a demo creates (:data:`DEMO_OUTPUTS`: demo.json, online_focus/,
source_data/, the models, figures and replays), and only in a folder it recognises as a demo's
(its demo.json, or the online_focus/config.json of a demo written before demo.json existed);
other files there are left alone. A folder that is not a demo's (a dataset, an online run, a
home folder) is refused in one line, and so is a demo folder that another process holds
(its lock, or the lock of its online_focus/ or source_data/ while ``online`` or ``collect``
writes there): the demo holds the lock of --out from its checks to its end.
"""

from __future__ import annotations

import os
import time
from pathlib import Path


def add_arguments(p):
    p.epilog = ("Run again with the same --out, the demo resumes (finished stages are reused) if "
                "its settings are the same, or a larger --iterations extends it (--eval-episodes "
                "may change); other settings are refused before any work: give another --out or "
                "--fresh.")
    p.add_argument("--out", default="demo_output", help="output folder (default demo_output/)")
    p.add_argument("--trajectories", type=int, default=24,
                   help="with --pretrain: source trajectories to collect (default 24)")
    p.add_argument("--actions", type=int, default=60,
                   help="with --pretrain: actions per source trajectory (default 60)")
    p.add_argument("--epochs", type=int, default=30, help="with --pretrain: pre-training epochs (default 30)")
    p.add_argument("--iterations", type=int, default=3, help="online iterations (default 3)")
    p.add_argument("--episodes", type=int, default=4, help="online episodes per iteration (default 4)")
    p.add_argument("--eval-episodes", type=int, default=2,
                   help="evaluation episodes per iteration (default 2)")
    p.add_argument("--workers", type=int, default=2,
                   help="with --pretrain: processes for data collection (default 2)")
    p.add_argument("--seed", type=int, default=0,
                   help="random seed of the collection, pre-training, online run and replay (default 0)")
    p.add_argument("--scenario", default="target_rope_soft",
                   help="target scene, rope or watering (default target_rope_soft, the online "
                        "experiments' scene; target_watering: the watering domain)")
    p.add_argument("--fresh", action="store_true",
                   help="delete the demo's outputs in --out first (only in a demo's folder; "
                        "without it, a demo of other settings in --out is refused; a larger "
                        "--iterations extends it)")
    p.add_argument("--pretrain", action="store_true",
                   help="collect source data in the domain's source scene (source_rope / "
                        "source_watering) and pre-train from scratch instead of starting from the "
                        "shipped model")
    p.add_argument("--model", default=None,
                   help="pre-trained model to start from without --pretrain (a file or a shipped "
                        "name; default: the shipped model of --scenario's domain, source_rope / "
                        "source_watering)")


# The demo's small budgets, on top of the domain's online defaults (with --iterations,
# --episodes and --seed).
DEMO_BUDGET = {"attempts_per_episode": 2, "planner_time_limit_s": 4.0, "max_actions_per_plan": 15}
EVAL_PLAN_TIME_LIMIT_S = 6.0

# What each stage shows, by domain (a domain without a line here: GENERIC_SCENES).
SCENES = {
    "rope": {"source": "floating grippers, free space", "target": "robot, engine bay, target rope",
             "replay": "RRT tree, planned vs executed rope"},
    "water": {"source": "free-space pours, tall container", "target": "shorter container, triple "
              "viscosity, a plant in the target", "replay": "RRT tree, planned vs executed container"},
}
GENERIC_SCENES = {"source": "the source scene", "target": "the target scene",
                  "replay": "RRT tree, planned vs executed states"}


def demo_config(args, domain: str, model):
    """The demo's OnlineConfig: the domain's online defaults, the demo's budgets on top."""
    from focus_drake.runs.domain_configs import domain_defaults
    from focus_drake.runs.online.config import OnlineConfig

    values = domain_defaults(domain, "online", OnlineConfig)
    values.update(DEMO_BUDGET, method="focus", scenario=args.scenario, pretrained=str(model),
                  iterations=args.iterations, episodes_per_iteration=args.episodes, seed=args.seed)
    return OnlineConfig(**values)


# The demo settings that define its outputs (demo.json). --eval-episodes is not one (the
# evaluation keeps each episode it ran), nor --workers (the data does not depend on it).
SETTINGS_FILE = "demo.json"


def demo_settings(args) -> dict:
    """What a demo in --out is: scenario, seed, online sizes and the source model (the
    shipped or given checkpoint, or what --pretrain collects and trains)."""
    from focus_drake.paths import resolve_model_path
    from focus_drake.runs.online.config import default_pretrained_for

    settings = {"scenario": args.scenario, "seed": args.seed, "iterations": args.iterations,
                "episodes": args.episodes}
    if not args.pretrain:
        try:
            path = resolve_model_path(args.model or default_pretrained_for(args.scenario))
            return {**settings, "model": str(path.resolve())}
        except FileNotFoundError:
            pass  # the demo pre-trains instead
    return {**settings, "model": "pre-trained in --out (--pretrain)", "trajectories": args.trajectories,
            "actions": args.actions, "epochs": args.epochs}


def recorded_settings(out: Path) -> dict | None:
    """The settings of the demo in ``out`` (demo.json; for a demo folder written before it,
    what its online run's config.json says), or None when ``out`` holds no demo."""
    from focus_drake.checks.fields import load_json

    for path in (out / SETTINGS_FILE, out / "online_focus" / "config.json"):
        try:
            record = load_json(path.read_text())
        except (OSError, ValueError):
            continue
        if path.name == SETTINGS_FILE:
            return record.get("settings") if isinstance(record, dict) else None
        c = record.get("config", {}) if isinstance(record, dict) else {}
        return {k: c[f] for k, f in (("scenario", "scenario"), ("seed", "seed"), ("iterations", "iterations"),
                                     ("episodes", "episodes_per_iteration")) if f in c}
    return None


# What a demo writes into --out (the source model with its sidecars: learning.workflow), with
# the kind of folder each sub-folder is. --fresh deletes these and nothing else.
DEMO_OUTPUTS = (SETTINGS_FILE, "online_focus", "source_data", "source_replay.html", "source_model.pt",
                "source_model.history.json", "source_model.loss.png", "source_model.weights.png",
                "evaluation.png", "episode_replay.html")
DEMO_FOLDERS = {"online_focus": "online run", "source_data": "dataset"}


def is_demo_folder(out: Path) -> bool:
    """``out`` holds a demo: its demo.json (or, written before it, online_focus/config.json)."""
    return recorded_settings(out) is not None or (out / "online_focus" / "config.json").is_file()


def _own_leftover(name: str) -> bool:
    """A temporary file of an atomic write (``.NAME.XXXX.tmp``, ``.stem.XXXX.npz``) or the lock."""
    from focus_drake.locks import LOCK_NAME

    return name == LOCK_NAME or (name.startswith(".") and name.endswith((".tmp", ".npz")))


def demo_entries(out: Path) -> list[Path]:
    """The demo's outputs present in ``out`` (DEMO_OUTPUTS), leftovers of its writes included."""
    from focus_drake.locks import LOCK_NAME

    found = {out / name for name in DEMO_OUTPUTS if os.path.lexists(out / name)}
    found |= {p for p in out.iterdir() if _own_leftover(p.name) and p.name != LOCK_NAME}
    return sorted(found)


def check_fresh(args) -> None:
    """With --fresh, refuse (one line) an --out that is not a demo's folder, or whose
    online_focus/ or source_data/ another process holds (--out itself: check_demo_folder);
    nothing is deleted here (:func:`delete_demo_outputs`, under the lock)."""
    from focus_drake.errors import ExistingOutputError
    from focus_drake.locks import FolderLockedError, lock_holder

    out = Path(args.out)
    if not args.fresh or not out.is_dir():
        return
    for folder in [out / name for name in DEMO_FOLDERS]:
        holder = lock_holder(folder) if folder.is_dir() else None
        if holder is not None:
            who = f"PID {holder}" if holder > 0 else "another process"
            raise FolderLockedError(f"--fresh: {folder} is being written by {who}; --fresh deletes "
                                    "nothing another process holds: wait for it or stop it")
    names = sorted(p.name for p in out.iterdir() if not _own_leftover(p.name))
    if names and not is_demo_folder(out):  # (a dataset or an online run: check_folder_kind)
        shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
        raise ExistingOutputError(f"--fresh: --out {out} holds no demo (no {SETTINGS_FILE}; it holds "
                                  f"{shown}); --fresh deletes only a demo's own outputs: give "
                                  "another --out, or delete it yourself")
    for name, kind in DEMO_FOLDERS.items():
        sub = out / name
        if sub.is_dir() and any(not _own_leftover(p.name) for p in sub.iterdir()):
            from focus_drake.data import folder_kind

            if folder_kind(sub) != kind:
                raise ExistingOutputError(f"--fresh: {sub} is not the demo's {kind} (its files are "
                                          "another kind's); --fresh deletes only a demo's own "
                                          "outputs: move it away, or delete it yourself")


def delete_demo_outputs(out: Path) -> None:
    """Delete the demo's outputs in ``out`` (checked by :func:`check_fresh`; the caller holds
    the lock of ``out``); a sub-folder is deleted while its own lock is held, so a writer that
    started there since the check is not deleted under."""
    import shutil

    from focus_drake.locks import FolderLock

    entries = demo_entries(out)
    # Every sub-folder's lock first: refused before anything is deleted.
    locks = [FolderLock(p, "demo --fresh") for p in entries if p.is_dir() and not p.is_symlink()]
    try:
        for lock in locks:
            lock.acquire()
        for path in entries:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)
    finally:
        for lock in locks:
            lock.release()


def check_demo_folder(args, holding: bool = False) -> None:
    """Refuse, before any work, a demo whose settings differ from those of the demo in --out
    (one line naming each; a larger --iterations is not refused: it extends the run), and with
    --fresh a folder it may not delete (:func:`check_fresh`; ``holding``: run() holds its lock)."""
    from focus_drake.errors import ExistingOutputError

    out = Path(args.out)
    if not holding:  # (run() takes the lock itself, refused there if another demo holds it)
        from focus_drake.locks import FolderLockedError, lock_holder

        holder = lock_holder(out) if out.is_dir() else None
        if holder is not None:
            who = f"PID {holder}" if holder > 0 else "another process"
            raise FolderLockedError(f"--out {out} is being written by {who}; one demo per --out at "
                                    "a time: wait for it or stop it, or choose another --out")
    check_fresh(args)
    stored = None if args.fresh else recorded_settings(out)
    if not stored:
        return
    asked = demo_settings(args)
    flags = {"model": "source model", "iterations": "--iterations", "episodes": "--episodes"}
    differs = [f"{flags.get(k, '--' + k)} {asked[k]} (the demo's: {stored[k]})" for k in stored
               if k in asked and asked[k] != stored[k]
               and not (k == "iterations" and asked[k] > stored[k])]
    if differs:
        raise ExistingOutputError(
            f"--out {out}: holds a {stored.get('scenario', '')} demo of other settings: asked for "
            f"{'; '.join(differs)}; use --out NEW for this demo, or --fresh to delete {out} and "
            "start over (a larger --iterations extends a demo)")
    run_dir = out / "online_focus"
    if (run_dir / "config.json").exists():
        # The run is resumed with the demo's whole OnlineConfig (run()): what that resume would
        # refuse after the first stages (other budgets, another version's defaults) is refused
        # here, before any work.
        from focus_drake.runs.domain_configs import scenario_domain
        from focus_drake.runs.online.run_folder import read_config, resume_differences

        asked_run = demo_config(args, scenario_domain(args.scenario) or "rope", demo_model(args, out))
        differ = resume_differences(read_config(run_dir), asked_run)
        if differ:
            raise ExistingOutputError(
                f"--out {out}: its online run online_focus was started with other settings: asked "
                f"for {differ}; use --out NEW for this demo, or --fresh to delete {out} and start over")


def demo_model(args, out: Path) -> Path:
    """The source model run() uses: the given or shipped checkpoint, or (--pretrain, or no
    shipped model) the one it trains in --out."""
    from focus_drake.paths import resolve_model_path
    from focus_drake.runs.online.config import default_pretrained_for

    if not args.pretrain:
        try:
            return resolve_model_path(args.model or default_pretrained_for(args.scenario))
        except FileNotFoundError:
            pass
    return out / "source_model.pt"


def shown_path(path: Path) -> str:
    """``path`` as the demo prints it: relative to the working folder when it is inside it (the
    shipped model in models/, like the demo's own outputs), else as it is. Links are not
    followed (``--out lnk`` prints lnk/...), and a working folder that is gone prints it as is."""
    try:
        return str(Path(os.path.abspath(path)).relative_to(os.getcwd()))
    except (ValueError, OSError):
        return str(path)


def run(args) -> int:
    from focus_drake.data import atomic_write_json, check_folder_kind
    from focus_drake.locks import FolderLock

    out = Path(args.out)
    with FolderLock(out, "demo"):  # one demo per --out at a time
        # Again under the lock (checked before any work too: commands.arguments).
        check_folder_kind(out, "demo", "--out")
        check_demo_folder(args, holding=True)
        if is_demo_folder(out):  # a killed demo's half-written files (not in a folder of the user's)
            from focus_drake.data import remove_stale_temporaries

            remove_stale_temporaries(out)
        if args.fresh:
            delete_demo_outputs(out)
        atomic_write_json(out / SETTINGS_FILE, {"settings": demo_settings(args)})  # what --out holds
        return run_stages(args)


def run_stages(args) -> int:
    """The demo's stages (run() holds the lock of --out)."""
    import numpy as np

    from focus_drake.runs.collect import collect_dataset
    from focus_drake.domains.base import unit_suffix
    from focus_drake.domains.registry import make_environment
    from focus_drake.runs.stats import plot_online_results, summarize, write_csv
    from focus_drake.learning.dynamics import DynamicsConfig
    from focus_drake.learning.trainer import pretrain_config
    from focus_drake.learning.workflow import pretrain_from_folders
    from focus_drake.runs.domain_configs import scenario_domain, validation_start
    from focus_drake.runs.online.episode import load_dynamics_checkpoint, load_mde_checkpoint
    from focus_drake.runs.online.loop import OnlineRun
    from focus_drake.runs.online.run_folder import dynamics_path, mde_path, paired_models
    from focus_drake.runs.online.evaluate import evaluate_run
    from focus_drake.runs.replays import record_episode
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.threads import use_thread_policy
    from focus_drake.viz import start_meshcat

    domain = scenario_domain(args.scenario) or "rope"  # --scenario was checked (commands.arguments)
    scenes = SCENES.get(domain, GENERIC_SCENES)
    # The domain's source scene and model size (its validation defaults; rope: source_rope and
    # the library's default model).
    source_defaults = ValidationConfig(**validation_start(domain, ValidationConfig))

    out = Path(args.out)
    use_thread_policy(1)
    t0 = time.time()
    outputs = {}

    # The stages, numbered as they run ("stage 2 of 4: ..."): with pre-training (asked for, or
    # no shipped model) 1 collect and 2 pre-train come first; without, 1 is the shipped model.
    stages = {"done": 0, "total": 4}

    def stage(text):
        stages["done"] += 1
        print(f"\n[{time.time() - t0:5.0f} s] stage {stages['done']} of {stages['total']}: {text}",
              flush=True)

    shipped = None
    source = None  # the pre-trained model, when it is loaded here (not pre-trained by the demo)
    given = args.model  # --model (None: the domain's shipped model)
    if not args.pretrain:
        from focus_drake.runs.online.config import default_pretrained_for
        from focus_drake.paths import resolve_model_path

        args.model = args.model or default_pretrained_for(args.scenario)
        try:
            shipped = resolve_model_path(args.model)
        except FileNotFoundError as exc:
            print(f"focus-drake demo: {exc}; collecting source data and pre-training from scratch "
                  "instead (as with --pretrain)", flush=True)
    if shipped is None:
        stages["total"] = 5
        stage(f"collecting random-action source data in {source_defaults.source_scenario} "
              f"({scenes['source']})")
        data = out / "source_data"
        replay = out / "source_replay.html"
        manifest = collect_dataset(source_defaults.source_scenario, args.trajectories, data, seed=args.seed,
                                   actions_per_trajectory=args.actions, resume=True,
                                   record=None if replay.exists() else str(replay), record_actions=10,
                                   workers=args.workers)
        outputs["source data"] = f"{data} ({manifest['transitions']} transitions)"
        outputs["source scene replay"] = replay

        stage("pre-training the dynamics model on the source data")
        model = out / "source_model.pt"
        if not model.exists():
            architecture = (DynamicsConfig() if source_defaults.hidden is None
                            else DynamicsConfig(hidden=source_defaults.hidden))
            pretrain_from_folders([data], model, pretrain_config(epochs=args.epochs, seed=args.seed),
                                  architecture, validation_fraction=0.15, progress=True)
        outputs["pre-trained model"] = model
        for png in sorted(out.glob("source_model*.png")):
            outputs["pre-training loss curves"] = png
    else:
        from focus_drake.checks.inputs import check_dynamics_checkpoint, default_model_label
        from focus_drake.learning.thresholds import describe, resolve_thresholds
        from focus_drake.runs.online.config import default_pretrained_for
        from focus_drake.paths import resolve_model_path

        args.model = args.model or default_pretrained_for(args.scenario)

        stage(f"the source model: the shipped pre-trained model '{args.model}' (nothing to collect or "
              "pre-train; --pretrain does both from scratch)")
        try:
            model = resolve_model_path(args.model)
        except FileNotFoundError as exc:
            print(f"focus-drake demo: {exc}; run with --pretrain to pre-train one")
            return 2
        # --model as the command line's check loaded it (into the scenario's domain); the
        # shipped default loaded so here. The online run below uses this model.
        if given:
            source = args.checked_models["model"]
        else:
            from focus_drake.domains.registry import load_any_scenario, scenario_domain_object

            source = check_dynamics_checkpoint(
                "--model", model, scenario_domain_object(load_any_scenario(args.scenario)),
                what=default_model_label(args.model, domain))
        card = model.with_suffix(".md")
        # the path once; the thresholds then say "its checkpoint" (describe(named=...); a new-user trial read the path 3 times)
        thresholds = resolve_thresholds(source, source.domain, checkpoint=model.name)
        print(f"  {shown_path(model)} ({describe(thresholds, source.domain.error_unit, named=model.name)})")
        outputs["pre-trained model (shipped)"] = model
        if card.exists():
            outputs["its data card"] = card

    stage(f"FOCUS online learning in the target scene ({scenes['target']})")
    run_dir = out / "online_focus"
    cfg = demo_config(args, domain, model)
    # Resumed as asked: the same settings (a larger --iterations extends the run).
    online = OnlineRun(run_dir, cfg, resume=(run_dir / "config.json").exists(), pretrained=source)
    online.run(progress=True)
    outputs["online run (config, data, models, metrics)"] = run_dir
    outputs["online report"] = run_dir / "report.txt"

    stage("evaluating each iteration's frozen models (no random accepts)")
    rows = evaluate_run(run_dir, episodes_per_iteration=args.eval_episodes,
                        plan_time_limit_s=EVAL_PLAN_TIME_LIMIT_S,
                        progress=True, env=online.env)
    table = summarize(rows)
    write_csv(table, run_dir / "evaluation_summary.csv")
    outputs["evaluation figure (like Fig. 4)"] = plot_online_results(table, out / "evaluation.png",
                                                                   title="demo evaluation (FOCUS)")

    stage("recording a planned-and-executed episode with the final models")
    env = make_environment(online.config.scenario, meshcat=start_meshcat())
    last = args.iterations - 1
    models = paired_models(load_dynamics_checkpoint(dynamics_path(run_dir, last), env.domain),
                           load_mde_checkpoint(mde_path(run_dir, last), env.domain)
                           if mde_path(run_dir, last).exists() else None, mde_path(run_dir, last))
    metrics = record_episode(env, models, env.tasks()[0], online.episode_config, out / "episode_replay.html",
                             rng=np.random.default_rng(args.seed))
    outputs[f"episode replay ({scenes['replay']})"] = out / "episode_replay.html"

    print((run_dir / "report.txt").read_text())
    print(f"last episode: task {env.tasks()[0].name}, success {metrics['success']}, final distance "
          f"{metrics['final_goal_distance']:.3f}{unit_suffix(env.domain.goal_distance_unit)}")
    print(f"demo finished in {time.time() - t0:.0f} s; outputs:")
    for name, path in outputs.items():
        print(f"  {name}: {shown_path(path) if isinstance(path, Path) else path}")
    return 0


def resume_hint(args) -> str:
    """Every stage resumes (the CLI's line after Ctrl-C)."""
    return f"the same command{' without --fresh' if args.fresh else ''} resumes from {args.out}"
