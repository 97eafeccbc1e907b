"""The offline validation's settings (:class:`ValidationConfig`, saved as the run's config.json)
and the quick run's (:func:`small_config`)."""

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from focus_drake.checks.fields import check_names, load_json
from focus_drake.errors import InputError
from focus_drake.learning.defaults import METHODS
from focus_drake.yaml_config import KeepsTuples

BASELINES = ("all_data", "low_initial_error")
FINETUNE_TRAININGS = ("one_step", "trajectory")
METHODS_WHY = "the validation compares focus with baselines"  # why methods must include focus


@dataclass
class ValidationConfig(KeepsTuples):
    """Every setting of one validation run (written to ``config.json``; loads with pydrake's
    ``yaml_load_typed``, see :mod:`focus_drake.yaml_config`; the sequences are tuples at run
    time)."""

    _tuple_fields = ("collect_seeds", "hidden", "methods", "seeds")

    # datasets (None: collect into the run folder)
    source_data: str | None = None
    target_train_data: str | None = None
    target_validation_data: str | None = None
    pretrained_model: str | None = None  # None: pre-train on source_data
    source_scenario: str = "source_rope"
    target_scenario: str = "target_rope"  # the scene with the robot and the obstacles
    actions_per_trajectory: int | None = None  # None: the scenario's
    source_trajectories: int = 100
    target_train_trajectories: int = 63  # about 6288 transitions at 100 actions each
    target_validation_trajectories: int = 20
    collect_seeds: list[int] = (0, 1, 2)  # source, target train, target validation
    validation_transitions: int | None = 792  # free-space transitions kept (None: all)
    # model and training
    hidden: list[int] | None = None  # None: the library default
    pretrain_epochs: int = 50
    pretrain_batch_size: int = 64
    pretrain_validation_fraction: float = 0.1
    finetune_epochs: int = 20
    finetune_batch_size: int = 32
    lr: float = 1e-3
    grad_clip_norm: float | None = 0.01
    horizon: int = 1
    # "one_step": fine-tune on windows of `horizon` transitions (1: one-step, the validation as
    # it was); "trajectory": each target trajectory one example (pieces of at most
    # trajectory_window), rolled out open loop, the product of consecutive masks (the online
    # fine-tune's default, docs/online.md "The fine-tune"); finetune_repeat passes per epoch
    finetune_training: str = "one_step"
    finetune_repeat: int = 1
    trajectory_window: int = 100
    phi: str = "0.5j"
    gamma: float | None = None  # None: the pre-trained checkpoint's calibrated gamma (else the domain's)
    methods: list[str] = METHODS
    seeds: list[int] = (0, 1, 2, 3, 4)
    bootstrap_samples: int = 10000
    small: bool = False

    def __post_init__(self):
        for name in ("source_data", "target_train_data", "target_validation_data", "pretrained_model"):
            if getattr(self, name) is not None and not str(getattr(self, name)).strip():
                raise InputError(f"{name}: empty; give a folder or a model, or null to collect or pre-train")
        self.methods = check_names("methods", self.methods, METHODS, required="focus", why=METHODS_WHY,
                                   error=InputError)
        if self.finetune_training not in FINETUNE_TRAININGS:
            raise InputError(f"finetune_training: unknown '{self.finetune_training}'; known: "
                             f"{', '.join(FINETUNE_TRAININGS)}")
        self.seeds = tuple(int(s) for s in self.seeds)
        self.collect_seeds = tuple(int(s) for s in self.collect_seeds)
        if self.hidden is not None:
            self.hidden = tuple(int(h) for h in self.hidden)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, d: dict) -> "ValidationConfig":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise InputError(f"unknown validation config fields {unknown}")
        return cls(**d)

    @classmethod
    def from_file(cls, path) -> "ValidationConfig":
        """A run's ``config.json``: every field known, of its type and in its range
        (InputError, one line naming the file and the field, e.g. ``config.json:
        actions_per_trajectory: expected int, got str 'many'``)."""
        from focus_drake.runs.domain_configs import check_fields

        try:
            d = load_json(Path(path).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"cannot read validation config {path}: {exc}") from exc
        check_fields(d, cls, str(path))
        try:
            return cls.from_dict(d)
        except InputError as exc:  # the rules of __post_init__, which name their field
            raise InputError(f"{path}: {exc}") from None


TRAJECTORIES_FIELD = {"source": "source_trajectories", "target_train": "target_train_trajectories",
                      "target_validation": "target_validation_trajectories"}
PRETRAIN_FIELDS = ("hidden", "pretrain_epochs", "pretrain_batch_size", "pretrain_validation_fraction",
                   "source_scenario")  # unused with a pre-trained model given


def dataset_plan(config: ValidationConfig) -> dict:
    """Where each of a run's three datasets comes from, the one place that decides it
    (:func:`~focus_drake.runs.validation.data.prepare_datasets` follows it,
    :func:`unused_settings` reads it): {"source" | "target_train" | "target_validation":
    None (not needed: the pre-trained model is given, and a source folder given is not read),
    ("given", folder) or ("collect", scenario, trajectories, seed)}. ``collect_seeds`` [0] is
    the source's, [1] the training data's, [2] the validation data's."""
    plan = {}
    for which, (key, given, scenario) in enumerate((
            ("source", config.source_data, config.source_scenario),
            ("target_train", config.target_train_data, config.target_scenario),
            ("target_validation", config.target_validation_data, config.target_scenario))):
        if key == "source" and config.pretrained_model is not None:
            plan[key] = None
        elif given is not None:
            plan[key] = ("given", str(given))
        else:
            plan[key] = ("collect", scenario, getattr(config, TRAJECTORIES_FIELD[key]), config.collect_seeds[which])
    return plan


def unused_settings(config: ValidationConfig) -> list[str]:
    """The fields of ``config`` a run with it does not use, because a data folder or the
    pre-trained model is given (from :func:`dataset_plan`; config.json keeps every field, so
    that ``--config`` reruns it; results.json's ``datasets_used`` says what the run used
    instead). The target scenario is used either way (the scene the target data were collected
    in: the given folders'), the source scenario unless the model is given. ``collect_seeds`` is
    used in part ([0] also pre-trains and splits the source data, [2] also draws the validation
    subset under ``validation_transitions``) and is never listed."""
    plan = dataset_plan(config)
    unused = []
    if plan["source"] is None:  # the model is given: no pre-training, and no source data read
        unused += list(PRETRAIN_FIELDS) + (["source_data"] if config.source_data is not None else [])
    unused += [TRAJECTORIES_FIELD[key] for key, how in plan.items() if how is None or how[0] == "given"]
    if not any(how is not None and how[0] == "collect" for how in plan.values()):
        unused += ["actions_per_trajectory"]
    return unused


def small_config(**overrides) -> ValidationConfig:
    """A quick end-to-end run: few short trajectories, a small model, 2 seeds, few epochs."""
    base = dict(source_trajectories=8, target_train_trajectories=6, target_validation_trajectories=3,
                actions_per_trajectory=25, validation_transitions=None, hidden=(128, 128),
                pretrain_epochs=15, finetune_epochs=5, seeds=(0, 1), bootstrap_samples=2000,
                small=True)
    base.update(overrides)
    return ValidationConfig(**base)
