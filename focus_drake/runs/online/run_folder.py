"""The run folder: where each file of a run lives, reading its config, episodes and models back,
checking a folder belongs to a configuration.

Part of the package :mod:`focus_drake.runs.online`."""

import copy
import json
from dataclasses import replace
from pathlib import Path

from focus_drake.checks.fields import load_json
from focus_drake.data import trajectories_to_transitions
from focus_drake.errors import UserError
from focus_drake.runs.online.config import OnlineConfig, RunError
from focus_drake.runs.online.episode import Models, load_dynamics_checkpoint, load_mde_checkpoint
from focus_drake.runs.online.records import read_episode, read_iteration, read_text


def _paths(run_dir: Path):
    return {
        "config": run_dir / "config.json", "data": run_dir / "data", "episodes": run_dir / "episodes",
        "models": run_dir / "models", "iterations": run_dir / "iterations",
    }


def models_source(cfg: OnlineConfig, iteration: int) -> int:
    """The iteration whose fine-tuned models the episodes of ``iteration`` plan with: i - 1, or
    i - 2 with asynchronous fine-tuning (negative: the pre-trained model)."""
    return iteration - (2 if cfg.async_finetune else 1)


def iteration_record_path(run_dir, iteration: int) -> Path:
    return Path(run_dir) / "iterations" / f"iteration_{iteration:03d}.json"


def episode_record_path(run_dir, k: int) -> Path:
    return Path(run_dir) / "episodes" / f"episode_{k:06d}.json"


def dynamics_path(run_dir: Path, iteration: int) -> Path:
    return Path(run_dir) / "models" / f"dynamics_{iteration:03d}.pt"


def mde_path(run_dir: Path, iteration: int) -> Path:
    return Path(run_dir) / "models" / f"mde_{iteration:03d}.pt"


def iteration_done(run_dir: Path, iteration: int) -> bool:
    return iteration_record_path(run_dir, iteration).exists()


def finished_iterations(run_dir, cfg: OnlineConfig | None = None) -> list[int]:
    """The iterations of a run whose fine-tuning finished (their record exists)."""
    cfg = cfg or read_config(run_dir)
    return [i for i in range(cfg.iterations) if iteration_done(run_dir, i)]


def read_config(run_dir) -> OnlineConfig:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise RunError(f"no run here: {path} is missing")
    try:
        d = load_json(read_text(path, "run config"))
    except json.JSONDecodeError as exc:
        raise RunError(f"corrupt run config {path}: {exc}") from None
    config = d.get("config") if isinstance(d, dict) else None
    if not isinstance(config, dict):
        raise RunError(f"{path}: field 'config': expected a mapping of the run's settings, got {config!r}")
    check_config_fields(config, path)
    return OnlineConfig.from_dict(config)


def check_config_fields(config: dict, path) -> None:
    """Every key of a run's config.json an OnlineConfig field of its type (the checker of
    every YAML file, :func:`focus_drake.checks.fields.check_value`): one RunError line
    ``<run>/config.json: field 'iterations': expected int, got float 2.5`` (a hand edit);
    ranges are OnlineConfig.validate's."""
    import difflib
    import typing

    from focus_drake.checks.fields import check_value

    hints = typing.get_type_hints(OnlineConfig)
    for key, value in config.items():
        if key not in hints:
            close = difflib.get_close_matches(str(key), list(hints), n=1)
            raise RunError(f"{path}: field '{key}': unknown field ("
                           + (f"did you mean '{close[0]}'?" if close else
                              "focus-drake online --help lists the settings") + ")")
        check_value(hints[key], value, f"field '{key}'", str(path), error=RunError)
        if isinstance(value, str) and float in typing.get_args(hints[key]) + (hints[key],):
            config[key] = float(value)  # "2e-3" is a number, as in the YAML files


def resume_differences(stored: OnlineConfig, asked: OnlineConfig, name=None) -> str:
    """What a resume of the run ``stored`` cannot take from the settings ``asked``: every
    field that differs but a larger ``iterations`` (which extends the run), as
    ``scenario 'target_watering' (the run's: 'target_rope_soft')`` ("" when nothing;
    ``name``: field -> how to call it, the flag on the command line)."""
    from dataclasses import asdict

    name = name or (lambda field: field)
    s, a = asdict(stored), asdict(asked)
    return "; ".join(f"{name(k)} {a[k]!r} (the run's: {s[k]!r})" for k in s
                     if a[k] != s[k] and not (k == "iterations" and a[k] > s[k]))


def completed_episodes(run_dir) -> int:
    """Number of consecutive finished episodes from episode 0."""
    k = 0
    while episode_record_path(run_dir, k).exists():
        k += 1
    return k


def read_episode_rows(run_dir) -> list[dict]:
    return [read_episode(episode_record_path(run_dir, k)) for k in range(completed_episodes(run_dir))]


def thresholds_line(run_dir, named: str | None = None) -> str:
    """``gamma ... (source), d_max ... (source)`` from a run's config.json (``named``: the
    pre-trained model the line follows, :func:`focus_drake.learning.thresholds.describe`)."""
    from focus_drake.learning.thresholds import describe

    try:
        t = load_json((Path(run_dir) / "config.json").read_text()).get("thresholds")
    except (OSError, ValueError, AttributeError):  # (not UTF-8, not JSON, not an object)
        t = None
    return describe(t, named=named) if t else "gamma / d_max: not recorded (run started before calibration)"


def load_pretrained(cfg: OnlineConfig):
    """The run's pre-trained dynamics model (``cfg.pretrained``), loaded into the domain of the
    run's scenario (its parameters checked); RunError naming it. What a run loads when it is
    not handed the model (``OnlineRun(..., pretrained=None)``), once."""
    from focus_drake.domains.registry import load_any_scenario, scenario_domain_object
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.paths import resolve_model_path

    domain = scenario_domain_object(load_any_scenario(cfg.scenario))
    try:
        return load_dynamics(resolve_model_path(cfg.pretrained), domain)
    except (UserError, FileNotFoundError) as exc:  # a bad or missing file; not a bug
        raise RunError(f"the run's pre-trained model: {exc}") from None


def run_thresholds(cfg: OnlineConfig, pretrained=None) -> dict:
    """gamma and d_max of a run with where each came from (flag / checkpoint / domain default);
    written to config.json when the run starts. ``pretrained``: the run's pre-trained model
    (only read here); None: the checkpoint is loaded for them."""
    from focus_drake.learning.thresholds import resolve_thresholds

    model = load_dynamics_checkpoint(cfg.pretrained, None) if pretrained is None else pretrained
    return resolve_thresholds(model, model.domain, gamma=cfg.gamma, d_max=cfg.d_max,
                              checkpoint=str(cfg.pretrained))


def recorded_thresholds(run_dir, cfg: OnlineConfig | None = None, pretrained=None) -> dict:
    """The thresholds a run resolved when it started: config.json's ``"thresholds"``; a folder
    written before they were recorded resolves them now by the same rule (:func:`run_thresholds`:
    the flags', else the pre-trained checkpoint's, else the domain's; ``pretrained``: the run's
    pre-trained model if loaded already), as its consumers did."""
    path = Path(run_dir) / "config.json"
    try:
        t = load_json(path.read_text()).get("thresholds")
    except (OSError, json.JSONDecodeError, AttributeError):
        t = None
    if isinstance(t, dict) and t.get("gamma") is not None and t.get("d_max") is not None:
        return t
    return run_thresholds(cfg or read_config(run_dir), pretrained)


def with_thresholds(cfg: OnlineConfig, thresholds: dict) -> OnlineConfig:
    """``cfg`` with gamma and d_max the run's resolved floats: the settings its episodes and
    fine-tunes use. Never written back: config.json keeps the settings as given (None: not
    given), which ``--resume`` compares."""
    return replace(cfg, gamma=float(thresholds["gamma"]), d_max=float(thresholds["d_max"]))


def run_config(run_dir, pretrained=None) -> OnlineConfig:
    """A run's settings with its resolved thresholds (:func:`with_thresholds`), for the code that
    plans and fine-tunes; :func:`read_config` gives the recorded settings. ``pretrained``: as
    for :func:`recorded_thresholds`."""
    cfg = read_config(run_dir)
    return with_thresholds(cfg, recorded_thresholds(run_dir, cfg, pretrained))


def check_run_records(run_dir, cfg) -> None:
    """Every record of the run in ``run_dir`` (of OnlineConfig ``cfg``) readable and of its
    fields' types, and each finished episode's trajectory present (the episode record is
    written after it); a ``RunError`` line naming the first file that is not."""
    from focus_drake.data import trajectory_path

    run_dir = Path(run_dir)
    for k in range(completed_episodes(run_dir)):
        read_episode(episode_record_path(run_dir, k))
        path = trajectory_path(run_dir / "data", k)
        if not path.is_file():  # (plans files are optional: runs made before them have none)
            raise RunError(f"{path} is missing: episode {k}'s trajectory, written before its "
                           f"{episode_record_path(run_dir, k).name}; the run is not whole "
                           "(restore the file, or start a new run)")
    for it in range(cfg.iterations):
        path = iteration_record_path(run_dir, it)
        if path.exists():
            read_iteration(path)
    for path in sorted((run_dir / "evaluation").glob("eval_*_*.json")):
        read_episode(path)


def check_run_folder(run_dir, cfg: OnlineConfig, pretrained) -> None:
    """Before resuming: every record readable and each recorded episode's trajectory there
    (:func:`check_run_records`), every episode file of the
    run's scenario and seed, and every dynamics checkpoint in models/ of the domain and shapes
    of ``pretrained``, the run's pre-trained model, which must be the one the run started from
    (config.json's ``pretrained_fingerprint``) (RunError naming the file and the field)."""
    from focus_drake.data import list_trajectories
    from focus_drake.checks.integrity import (fingerprint_mismatch, read_fingerprint,
                                       scenario_fingerprint)
    from focus_drake.learning.checkpoint import read_checkpoint
    from focus_drake.domains.registry import load_any_scenario

    run_dir = Path(run_dir)
    check_run_records(run_dir, cfg)
    expected = scenario_fingerprint(load_any_scenario(cfg.scenario), cfg.seed)
    for path in list_trajectories(run_dir / "data") if (run_dir / "data").is_dir() else []:
        fp = read_fingerprint(path)
        if fp is not None:
            err = fingerprint_mismatch(path, fp, expected, f"the run's config (scenario {cfg.scenario}, seed {cfg.seed})")
            if err is not None:
                raise RunError(str(err))
    from focus_drake.learning.pairing import FINGERPRINT_PREFIX, dynamics_fingerprint, dynamics_label, short

    cfg_path = run_dir / "config.json"
    recorded = load_json(cfg_path.read_text()).get("pretrained_fingerprint")
    if recorded is not None and not (isinstance(recorded, str) and recorded.startswith(FINGERPRINT_PREFIX)):
        raise RunError(f"{cfg_path}: field 'pretrained_fingerprint' is {recorded!r}, not a "
                       f"'{FINGERPRINT_PREFIX}...' fingerprint (restore the file, or start a new run)")
    given = dynamics_fingerprint(pretrained)
    if recorded is not None and recorded != given:  # (runs started before it was recorded: None)
        raise RunError(f"{cfg_path}: field 'pretrained_fingerprint': the run started from the pre-trained "
                       f"model {short(recorded)}, but the one given ({dynamics_label(pretrained)}) is "
                       f"{short(given)}; resume with the run's own model (restore the file, or start a new run)")
    reference = {"domain": pretrained.domain.name, "shapes": pretrained.shapes}
    ref_shapes = reference["shapes"]
    for path in sorted((run_dir / "models").glob("dynamics_*.pt")):
        try:
            payload = read_checkpoint(path)
        except UserError as exc:
            raise RunError(str(exc)) from None
        if payload.get("domain") != reference.get("domain"):
            raise RunError(f"{path}: field 'domain' is {payload.get('domain')!r} but the run's "
                           f"pre-trained model {cfg.pretrained} is {reference.get('domain')!r}")
        shapes = payload.get("shapes", {})
        for key in sorted(set(ref_shapes) | set(shapes)):
            if shapes.get(key) != ref_shapes.get(key):
                raise RunError(f"{path}: field 'shapes.{key}' is {shapes.get(key)} but the run's "
                               f"pre-trained model {cfg.pretrained} has {ref_shapes.get(key)}; "
                               f"it is not this run's checkpoint")


def unrecorded_outputs(run_dir) -> list[Path]:
    """The files of a step that was cut short (a kill between the renames of its staged
    writes, focus_drake.data.staged_writes): an episode's trajectory (data/traj_K.npz) and
    plans (plans/plans_K.npz) without its record (episodes/episode_K.json), a fine-tune's
    models/dynamics_III.pt and models/mde_III.pt without its iterations/iteration_III.json.
    Each step writes its record last, so a record means that all of the step's files are
    there; files without one are a half-written set, which nothing may read."""
    import re

    run_dir = Path(run_dir)
    found = []
    patterns = {"data": (re.compile(r"^traj_(\d{6})\.npz$"), episode_record_path),
                "plans": (re.compile(r"^plans_(\d{6})\.npz$"), episode_record_path),
                "models": (re.compile(r"^(?:dynamics|mde)_(\d{3})\.pt$"), iteration_record_path)}
    for sub, (pattern, record_of) in patterns.items():
        folder = run_dir / sub
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            m = pattern.match(path.name)
            if m and path.is_file() and not record_of(run_dir, int(m.group(1))).exists():
                found.append(path)
    return found


def roll_back_unrecorded(run_dir) -> list[Path]:
    """Remove :func:`unrecorded_outputs` (only under the run folder's lock: no other process
    writes there then, so each is a dead step's); returns them. The step is then redone from
    nothing, as if it had never started (its random stream depends only on its index)."""
    removed = unrecorded_outputs(run_dir)
    for path in removed:
        path.unlink()
    return removed


def _count_transitions(run_dir, iteration, cfg) -> int:
    """Target transitions the episodes of ``iteration`` were trained on."""
    source = models_source(cfg, iteration)
    if source < 0:
        return 0
    path = iteration_record_path(run_dir, source)
    return int(read_iteration(path).get("transitions", 0)) if path.exists() else 0


def with_inference_precision(models: Models, cfg: OnlineConfig) -> Models:
    """``models`` set to the run's inference precision (bf16 only on a CPU with native bf16:
    :func:`focus_drake.learning.precision.resolve_precision`, as config.json records it)."""
    from focus_drake.learning.precision import resolve_precision

    used = resolve_precision(cfg.inference_precision)
    for model in (models.dynamics, models.mde):
        if model is not None and hasattr(model, "inference_precision"):
            model.inference_precision = used
    return models


def models_for_iteration(run_dir, cfg: OnlineConfig, iteration: int, domain,
                         pretrained=None) -> Models:
    """The models the episodes of ``iteration`` plan with: those fine-tuned after iteration
    i-1 (i-2 with asynchronous fine-tuning), the pre-trained model before any: a copy of
    ``pretrained`` (the run's, loaded once: :class:`~focus_drake.runs.online.loop.OnlineRun`;
    a copy, as the episodes set its precision), or, None, loaded here (a worker process)."""
    source = models_source(cfg, iteration)
    if source < 0:
        model = (load_dynamics_checkpoint(cfg.pretrained, domain) if pretrained is None
                 else copy.deepcopy(pretrained))
        return with_inference_precision(Models(model, None), cfg)
    dyn = load_dynamics_checkpoint(dynamics_path(run_dir, source), domain)
    mde = load_mde_checkpoint(mde_path(run_dir, source), domain) if cfg.uses_mde and mde_path(run_dir, source).exists() else None
    if cfg.uses_mde and mde is None and _episode_transitions(run_dir, (source + 1) * cfg.episodes_per_iteration) is not None:
        raise RunError(f"MDE checkpoint missing: {mde_path(run_dir, source)}")
    return with_inference_precision(paired_models(dyn, mde, mde_path(run_dir, source)), cfg)


def frozen_models(run_dir, cfg: OnlineConfig, iteration: int, domain) -> Models:
    """The models fine-tuned after ``iteration`` (what evaluation plans with)."""
    run_dir = Path(run_dir)
    dyn = load_dynamics_checkpoint(dynamics_path(run_dir, iteration), domain)
    mde = (load_mde_checkpoint(mde_path(run_dir, iteration), domain)
           if cfg.uses_mde and mde_path(run_dir, iteration).exists() else None)
    return with_inference_precision(paired_models(dyn, mde, mde_path(run_dir, iteration)), cfg)


def paired_models(dynamics, mde, mde_file) -> Models:
    """Models(dynamics, mde) of a run folder, after checking that ``mde`` (models/mde_III.pt)
    was trained with ``dynamics`` (models/dynamics_III.pt): a mismatch (a file replaced by
    hand) is a RunError naming both; an MDE of an older run that records no fingerprint is
    accepted silently (the folder's pairing is by construction,
    :mod:`focus_drake.learning.pairing`)."""
    from focus_drake.learning.pairing import MDEPairingError, check_pairing

    try:
        # no override to name: a run folder's pair is its own (a mismatch is a damaged folder)
        check_pairing(mde, dynamics, mde_label=f"MDE {mde_file}", unrecorded="accept",
                      override=None)
    except MDEPairingError as exc:
        raise RunError(str(exc)) from None
    return Models(dynamics, mde)


def _episode_transitions(run_dir: Path, num_episodes: int):
    from focus_drake.data import load_trajectory, trajectory_path

    trajs = [load_trajectory(trajectory_path(Path(run_dir) / "data", k)) for k in range(num_episodes)]
    trajs = [t for t in trajs if t["actions"].shape[0] > 0]
    if not trajs:
        return None
    keep = ("states", "actions", "contact")
    return trajectories_to_transitions([{k: t[k] for k in keep} for t in trajs])


def phi_steps_before(run_dir, iteration: int) -> int:
    """Fine-tuning steps taken by the iterations before ``iteration`` (from their records)."""
    if iteration <= 0:
        return 0
    path = iteration_record_path(run_dir, iteration - 1)
    try:
        record = read_iteration(path)
    except OSError as exc:
        raise RunError(f"the global phi counter needs {path}: {exc}") from None
    if "phi_steps_total" not in record:
        if "dynamics" not in record:  # an iteration without data: no steps, none before it either
            return phi_steps_before(run_dir, iteration - 1)
        raise RunError(f"{path}: field 'phi_steps_total' missing (written before the global phi counter)")
    return int(record["phi_steps_total"])
