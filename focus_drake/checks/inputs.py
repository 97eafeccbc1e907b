"""The checks of values, paths, checkpoints, scenarios and the online configuration, each raising
one :class:`~focus_drake.errors.UserError` that names the flag or field.

Used by the command line (:mod:`focus_drake.commands.arguments`) and by the library (``OnlineConfig.validate``). It imports nothing of the run machinery
(``online``, ``sweep``, ``commands``), so that those can use it without an import cycle.
"""

from __future__ import annotations

import math
import os
from dataclasses import fields
from pathlib import Path

from focus_drake.checks.fields import AT_LEAST_0, AT_LEAST_1, MAX_MAGNITUDE, POSITIVE, SEED_RULE
from focus_drake.errors import InputError, MissingInputError, OutputPathError
from focus_drake.checks.scenarios import MAX_ACTIONS_PER_TRAJECTORY

# Sizes bounded so that a typo is refused before any work instead of exhausting the machine
# (issue 30: `collect --trajectories 1000000000` allocated 5.4 GB in 20 s). A dataset of
# MAX_TRAJECTORIES files is far beyond the paper's (24-100 per scene); the actions per
# trajectory share the scenario's bound. MAX_HIDDEN: the widest layer; and a model is refused
# whose training would need more than half of this machine's memory (check_hidden).
MAX_TRAJECTORIES = 100_000
TRAJECTORIES = (1, True, MAX_TRAJECTORIES)
ACTIONS = (1, True, MAX_ACTIONS_PER_TRAJECTORY)
MAX_HIDDEN = 8192

# --- rules -----------------------------------------------------------------------------------
# (lower bound, inclusive?, upper bound or None); numbers are also required to be finite, and a
# float of magnitude at most MAX_MAGNITUDE: the bound that checks.fields.check_types puts on
# every float field of a YAML file and of a run's config.json, so that a value a flag accepts
# when a run starts is accepted when its config.json is read again (a --episode-time-limit-s
# of 1e9 ran, then every --resume refused its config.json). The same tables serve the flags,
# the domains' YAML defaults and config.json (runs.domain_configs, runs.online.run_folder).
# (Defined in checks.fields, which the scenario schemas use without this module's imports.)

# Flags by argparse dest, the same rule in every verb that has the flag.
FLAG_RULES = {
    "trajectories": TRAJECTORIES, "actions": ACTIONS, "record_actions": ACTIONS,
    "workers": (1, True, 256), "seed": SEED_RULE, "epochs": AT_LEAST_1,
    "pretrain_epochs": AT_LEAST_1, "batch_size": AT_LEAST_1, "lr": POSITIVE,
    "horizon": AT_LEAST_1, "grad_clip": AT_LEAST_0, "val_fraction": (0, True, 1, False),
    "gamma": POSITIVE, "d_max": POSITIVE, "episodes": AT_LEAST_1, "eval_episodes": AT_LEAST_1,
    "plan_time_limit": POSITIVE, "eval_plan_time_limit": POSITIVE, "attempts": AT_LEAST_1,
    "task": AT_LEAST_0, "port": (1, True, 65535), "duration": POSITIVE,
    "seeds": AT_LEAST_1, "source_trajectories": TRAJECTORIES,
    "target_train_trajectories": TRAJECTORIES, "target_validation_trajectories": TRAJECTORIES,
    "eval_episodes_per_iteration": AT_LEAST_1, "percentile": (0, False, 100, False),
    "conv_channels": AT_LEAST_1, "conv_layers": AT_LEAST_1, "episode": AT_LEAST_0,
    "eval_iteration": AT_LEAST_0, "repeat": AT_LEAST_1, "trajectory_window": AT_LEAST_1,
}
# Per-verb exceptions to FLAG_RULES.
VERB_RULES = {
    "view": {"actions": (0, True, MAX_ACTIONS_PER_TRAJECTORY)},
    "demo": {"iterations": AT_LEAST_1},
}

# OnlineConfig fields (gamma and d_max: None = the checkpoint's calibrated value).
ONLINE_RULES = {
    "iterations": AT_LEAST_1, "episodes_per_iteration": AT_LEAST_1,
    "attempts_per_episode": AT_LEAST_1, "episode_time_limit_s": POSITIVE,
    "max_actions_per_plan": AT_LEAST_1, "seed": SEED_RULE, "planner_time_limit_s": POSITIVE,
    "planner_max_extensions": AT_LEAST_1, "planner_num_candidates": AT_LEAST_1,
    "planner_smoothing_tries": AT_LEAST_0, "planner_max_steps": AT_LEAST_1, "d_max": POSITIVE,
    "planner_not_progressing_extensions": AT_LEAST_1, "planner_random_target_candidates": AT_LEAST_1,
    "dynamics_epochs": AT_LEAST_1, "dynamics_batch_size": AT_LEAST_1, "dynamics_lr": POSITIVE,
    "dynamics_epochs_per_iteration": AT_LEAST_0, "dynamics_repeat": AT_LEAST_1,
    "dynamics_trajectory_window": AT_LEAST_1, "mde_epochs_per_iteration": AT_LEAST_0,
    "gamma": POSITIVE, "mde_epochs_initial": AT_LEAST_1, "mde_epochs": AT_LEAST_1,
    "mde_lr": POSITIVE, "replan_error": POSITIVE, "torch_threads": (1, True, 64),
    "workers": (1, True, 256), "mde_label_folds": (2, True, 100), "mde_crop_size": (4, True, 128),
    "mde_crop_resolution": POSITIVE,
}


def flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def format_numbers(numbers) -> str:
    """Sorted integers as a short text for messages: [0, 1, 2, 5] -> '0-2, 5' ('' if none)."""
    items = sorted(set(int(n) for n in numbers))
    parts, i = [], 0
    while i < len(items):
        j = i
        while j + 1 < len(items) and items[j + 1] == items[j] + 1:
            j += 1
        parts.append(str(items[i]) if i == j else f"{items[i]}-{items[j]}")
        i = j + 1
    return ", ".join(parts)


def check_number(name: str, value, rule) -> None:
    """Raise InputError naming ``name`` unless ``value`` is a finite number within ``rule``."""
    if value is None or isinstance(value, bool):
        return
    if not isinstance(value, (int, float)):
        return
    lo, lo_inclusive, hi = rule[:3]
    hi_inclusive = rule[3] if len(rule) > 3 else True
    if not math.isfinite(value):
        raise InputError(f"{name}: must be a finite number, got {value}")
    if isinstance(value, float) and abs(value) > MAX_MAGNITUDE:  # as config.json's check
        raise InputError(f"{name}: {value:g} is out of range (|value| <= {MAX_MAGNITUDE:g})")
    if lo is not None and (value < lo or (value == lo and not lo_inclusive)):
        raise InputError(f"{name}: must be {'>=' if lo_inclusive else '>'} {lo}, got {value}")
    if hi is not None and (value > hi or (value == hi and not hi_inclusive)):
        raise InputError(f"{name}: must be {'<=' if hi_inclusive else '<'} {hi}, got {value}")


def check_finite_numbers(args) -> None:
    """Every float flag finite and of magnitude at most MAX_MAGNITUDE (those without a rule too)."""
    for dest, value in vars(args).items():
        if isinstance(value, float):
            check_number(flag(dest), value, (None, True, None))


# --- paths -----------------------------------------------------------------------------------
def link_loop_error(name: str, path) -> InputError | None:
    """An InputError when ``path`` (or a folder on the way to it) is a loop of symbolic links,
    else None. Without it a loop read as "not found", "exists and is not a folder" or a
    traceback (issue 30), and a checkpoint written to ``--out LOOP`` replaced the link."""
    import errno

    try:
        os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return InputError(f"{name} {path}: a loop of symbolic links ({os.strerror(errno.ELOOP)}, "
                              "ELOOP); fix the link or give another path")
    except (TypeError, ValueError):  # not a path (a NUL byte, ...): the flag's own check says
        pass
    return None


def check_no_link_loops(args) -> None:
    """No text value of the command line (each may be a path) a loop of symbolic links."""
    for dest, value in vars(args).items():
        for item in value if isinstance(value, (list, tuple)) else [value]:
            if isinstance(item, (str, Path)) and str(item):
                err = link_loop_error(flag(dest), item)
                if err is not None:
                    raise err


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_file(name: str, path) -> None:
    """An output file: not a folder, its parent a folder that exists or can be made, writable."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise OutputPathError(f"{name} {path}: is a folder, expected a file path")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"{name} {path}: exists and is not writable")
    _check_parent(name, path, p.parent)


def check_output_folder(name: str, path) -> None:
    """An output folder: not a file, itself (or its nearest existing parent) writable."""
    if path is None:
        return
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"{name} {path}: is a file, expected a folder")
    if p.is_dir():
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputPathError(f"{name} {path}: the folder is not writable")
        return
    _check_parent(name, path, p.parent)


def check_writable_folders(name: str, root, subfolders) -> None:
    """Each existing folder of ``root`` a command will write in (``root`` itself for ".")
    writable, before any work: a read-only mount or an immutable ``models/`` was one line only
    after an episode had run (issue 30), or after the scene was built."""
    for sub in subfolders:
        p = Path(root) / sub
        if p.is_dir() and not os.access(p, os.W_OK | os.X_OK):
            try:
                read_only = bool(os.statvfs(p).f_flag & os.ST_RDONLY)
            except OSError:
                read_only = False
            why = ("on a read-only file system (EROFS)" if read_only else
                   "not writable (permission denied, or immutable: lsattr -d)")
            raise OutputPathError(f"{name} {root}: {p} is {why}; the command writes there")


def _check_parent(name, path, parent: Path) -> None:
    base = _nearest_existing(parent)
    if not base.is_dir():
        raise OutputPathError(f"{name} {path}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputPathError(f"{name} {path}: cannot write in {base} (permission denied or "
                              f"read-only)")


def check_input_file(name: str, path, label: str | None = None) -> Path:
    """An input file that exists and is not a folder (``label``: how messages name it,
    default ``"{name} {path}"``)."""
    p = Path(path)
    label = label or f"{name} {path}"
    if not p.exists():
        raise MissingInputError(f"{label}: file not found")
    if p.is_dir():
        raise MissingInputError(f"{label}: is a folder, expected a file")
    return p


def check_dataset_folder(name: str, path) -> None:
    """A dataset folder that exists, holds trajectories, is whole and is not being written
    (focus_drake.data.verify_dataset: its lock, the manifest's ``complete`` and count), before
    any work. The files' content (finite, of one scenario, as collected, no copies) is checked
    when they are loaded, before training (data.load_dataset)."""
    from focus_drake.data import list_trajectories, verify_dataset

    p = Path(path)
    if not p.exists():
        raise MissingInputError(f"{name} {path}: dataset folder not found")
    if not p.is_dir():
        raise MissingInputError(f"{name} {path}: is a file, expected a dataset folder")
    if not list_trajectories(p):
        raise MissingInputError(f"{name} {path}: no trajectory files (traj_*.npz) in it")
    verify_dataset(p, f"{name} {path}")


def resolve_checkpoint(name: str, spec, label: str | None = None) -> Path:
    """A checkpoint given as a path, or as the bare name of a shipped one (models/pretrained);
    ``label``: how messages name it (default ``"{name} {spec}"``)."""
    from focus_drake.paths import resolve_model_path

    try:
        return resolve_model_path(spec)
    except FileNotFoundError as exc:
        raise MissingInputError(f"{label or f'{name} {spec}'}: {exc}") from None


def default_model_label(model: str, domain_name: str) -> str:
    """How messages name a dynamics model the user did not name (``plan``, ``demo`` without
    ``--model``): the shipped model of the scenario's domain, as that default."""
    return (f"default model {model} (the shipped model of the scenario's {domain_name} domain; "
            f"--model to choose another)")


def _strip_path(message: str, path: Path) -> str:
    """A checkpoint error's text without its leading file name (the caller names it)."""
    for prefix in (f"MDE checkpoint {path}: ", f"checkpoint {path}: ", f"{path}: "):
        if message.startswith(prefix):
            return message[len(prefix):]
    return message


def load_checkpoint_arg(name: str, spec, kind: str = "dynamics", domain=None,
                        domain_from: str = "the scenario", what: str | None = None):
    """The model of a checkpoint a user named with flag or field ``name`` (``spec``: a file or
    a shipped model's name): a ``DynamicsModel`` (``kind`` "dynamics") or a
    ``ModelDeviationEstimator`` ("mde"), loaded in full (format, domain, the domain's
    parameters, shapes, weights). ``domain``: a Domain (parameters checked too) or a domain
    name, or None (the checkpoint's). Every command loads user-given checkpoints here, so that
    each problem is one line naming the flag, the file and what it is not::

        --model notes.txt: not a focus-drake checkpoint (not a file written by torch.save)
        --mde runs/model.pt: a dynamics checkpoint, expected an MDE checkpoint
        --pretrained source_watering: a 'water' checkpoint (field 'domain'), expected the 'rope' domain of the scenario

    Only a :class:`~focus_drake.learning.checkpoint.CheckpointError` (the loaders' error for a
    file that is not a usable checkpoint) becomes that line; any other exception is a bug and
    keeps its traceback. ``what``: how the messages name the checkpoint when it is not what
    the user typed (default ``"{name} {spec}"``; a command's default model, say "default model
    source_rope (the scenario's rope domain)"). The command works with the model returned
    here (the verb's check hands it on: :func:`focus_drake.commands.arguments.check_args`),
    so that it uses what was checked and the file is read once.
    """
    from focus_drake.learning.checkpoint import (FORMAT, KINDS, CheckpointError, load_dynamics,
                                                 load_payload, not_a_checkpoint)
    from focus_drake.learning.mde.estimator import CHECKPOINT_FORMAT, ModelDeviationEstimator

    if kind not in ("dynamics", "mde"):
        raise ValueError(f"kind must be 'dynamics' or 'mde', got {kind!r}")
    label = what or f"{name} {spec}"
    path = check_input_file(name, resolve_checkpoint(name, spec, label), label)
    fmt = FORMAT if kind == "dynamics" else CHECKPOINT_FORMAT
    wanted = domain if domain is None or isinstance(domain, str) else domain.name
    try:
        payload = load_payload(path)  # read once: the model built from it is returned
        if not isinstance(payload, dict) or payload.get("format") != fmt:
            raise not_a_checkpoint(path, payload, KINDS[fmt])
        if wanted is not None and payload.get("domain") != wanted:
            raise CheckpointError(f"{path}: a {payload.get('domain')!r} checkpoint (field "
                                  f"'domain'), expected the {wanted!r} domain of {domain_from}")
        if kind == "dynamics":
            return load_dynamics(path, domain, payload=payload)
        return ModelDeviationEstimator.load(path, domain, payload=payload)
    except CheckpointError as exc:  # a bad file; anything else is a bug and keeps its traceback
        raise InputError(f"{label}: {_strip_path(str(exc), path)}") from None


def check_dynamics_checkpoint(name: str, spec, domain=None, domain_from: str = "the scenario",
                              what: str | None = None):
    """A usable dynamics checkpoint (of ``domain`` if given: a Domain or its name); returns the
    loaded model (:func:`load_checkpoint_arg`)."""
    return load_checkpoint_arg(name, spec, "dynamics", domain, domain_from, what)


def check_mde_checkpoint(name: str, spec, domain=None, domain_from: str = "the scenario"):
    """A usable MDE checkpoint (:func:`load_checkpoint_arg`)."""
    return load_checkpoint_arg(name, spec, "mde", domain, domain_from)


def check_mde_pairing(name: str, spec, mde, dynamics, allow_mismatch: bool = False,
                      dynamics_text: str | None = None,
                      override: str = "--allow-mde-mismatch") -> None:
    """Refuse (InputError, one line naming flag ``name``, the MDE ``spec`` and both models) an
    MDE trained with another dynamics model than ``dynamics``, unless ``allow_mismatch``
    (:func:`focus_drake.learning.pairing.check_pairing`; an MDE that records no model is
    accepted with a warning)."""
    from focus_drake.learning.pairing import MDEPairingError, check_pairing

    try:
        check_pairing(mde, dynamics, allow_mismatch=allow_mismatch, mde_label=f"{name} {spec}",
                      dynamics_label_text=dynamics_text, override=override)
    except MDEPairingError as exc:
        raise InputError(str(exc)) from None


def check_scenario(name: str, spec):
    """Load and check a scenario in full (ScenarioError names the file and field)."""
    from focus_drake.domains.registry import load_any_scenario

    return load_any_scenario(spec)


# --- servers ---------------------------------------------------------------------------------
MESHCAT_HOST = "localhost"  # where focus_drake.viz.start_meshcat serves (never another interface)


def check_port_free(name: str, port, host: str = MESHCAT_HOST) -> None:
    """A TCP port a server (Meshcat) can listen on at ``host``: InputError ``--port 7123: in use
    (...)`` if another process listens there, or if the port needs privileges. None passes
    (the server picks a free port)."""
    import errno
    import socket

    if port is None:
        return
    try:
        addresses = socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)
    except socket.gaierror:
        return  # the server reports an unresolvable host itself
    for family, kind, proto, _, address in addresses:
        with socket.socket(family, kind, proto) as probe:
            # As a server binds: a port left in TIME_WAIT by a closed server is free.
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(address)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise InputError(f"{name} {port}: in use (another Meshcat or server?); choose "
                                     f"another or omit {name}") from None
                if exc.errno == errno.EACCES:
                    raise InputError(f"{name} {port}: not allowed (ports below 1024 need root); "
                                     f"choose another or omit {name}") from None
                # EADDRNOTAVAIL and the like (no IPv6 loopback): not this port's problem


# --- text values -----------------------------------------------------------------------------
def check_phi(name: str, value) -> None:
    if value is None:
        return
    from focus_drake.learning.losses import parse_phi

    try:
        phi = parse_phi(value)
        v = float(phi(0.0)), float(phi(1000.0))
    except (ValueError, TypeError) as exc:
        raise InputError(f"{name}: {exc}") from None
    if not all(math.isfinite(x) for x in v):
        raise InputError(f"{name}: the schedule {value!r} is not finite")


def check_hidden(name: str, value) -> None:
    if value is None:
        return
    from focus_drake.learning.dynamics import parse_hidden

    try:
        sizes = parse_hidden(value)
    except ValueError as exc:
        raise InputError(f"{name}: {exc}") from None
    if not sizes or any(not 1 <= h <= MAX_HIDDEN for h in sizes):
        raise InputError(f"{name}: hidden sizes must be 1..{MAX_HIDDEN}, like '512,512', got {value!r}")
    check_model_memory(name, sizes)


def check_model_memory(name: str, sizes) -> None:
    """Refuse hidden sizes whose training needs more than half of this machine's memory: the
    weights between consecutive layers, in float32, four times over (weights, gradients and
    Adam's two moments; the input and output layers, a few hundred wide, are left out)."""
    weights = sum(a * b for a, b in zip(sizes, sizes[1:]))
    need = 16 * weights
    try:
        memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not reported: not checked
        return
    if need > memory / 2:
        shown = ",".join(map(str, sizes)) if len(sizes) <= 6 else f"of {len(sizes)} layers ({sizes[0]},...)"
        raise InputError(f"{name}: hidden sizes {shown} make {weights:.3g} weights, "
                         f"about {need / 1e9:.0f} GB to train (float32 weights, gradients and Adam's "
                         f"two moments); this machine has {memory / 1e9:.0f} GB: give smaller sizes")


# --- the online configuration ----------------------------------------------------------------
def check_online_config(cfg, name=None, files: bool = True, pretrained=None):
    """Every OnlineConfig field in range, phi parsable and, with ``files``, the scenario
    loadable with tasks and the pre-trained checkpoint usable in the scenario's domain
    (InputError naming the field as ``name(field)`` says: the command line passes the flag,
    ``--episodes-per-iteration``; default ``OnlineConfig.episodes_per_iteration``).

    Returns the pre-trained model, loaded here in full into the scenario's domain (None
    without ``files`` or ``cfg.pretrained``), for the run to use. ``pretrained``: that model
    if the caller has it already (the command line's check): not loaded again, only its
    domain compared with the scenario's."""
    if name is None:
        def name(field):
            return f"OnlineConfig.{field}"

    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if f.name in ONLINE_RULES:
            check_number(name(f.name), value, ONLINE_RULES[f.name])
        elif isinstance(value, float):
            check_number(name(f.name), value, (None, True, None))
    check_phi(name("phi"), cfg.phi)
    if not files:
        return None
    from focus_drake.domains.registry import scenario_domain_object

    scenario = check_scenario(name("scenario"), cfg.scenario)
    if not scenario.tasks:
        raise InputError(f"{name('scenario')}: scenario {cfg.scenario} lists no tasks (start/goal "
                         f"pairs), which the online loop needs")
    if not cfg.pretrained:
        return None
    domain = scenario_domain_object(scenario)
    if pretrained is None:
        return check_dynamics_checkpoint(name("pretrained"), cfg.pretrained, domain)
    if (pretrained.domain.name != domain.name
            or pretrained.domain.parameters() != domain.parameters()):
        raise InputError(f"{name('pretrained')} {cfg.pretrained}: the model given for it is of the "
                         f"{pretrained.domain.name!r} domain (its parameters), expected the "
                         f"{domain.name!r} domain of the scenario")
    return pretrained
