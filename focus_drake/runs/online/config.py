"""The online run's configuration: every hyperparameter (saved as the run's config.json), the
methods, the planner settings of a run.

Part of the package :mod:`focus_drake.runs.online`."""

from dataclasses import dataclass, fields

from focus_drake.errors import InputError, UserError


METHODS = {
    # name: (dynamics fine-tuning method, plan with the MDE)
    "focus": ("focus", True),
    "all_data": ("all_data", True),
    "all_data_no_mde": ("all_data", False),
}


PHI_COUNTERS = ("fine_tune", "global")


MDE_LABELS = ("open_loop", "one_step")


MDE_LABEL_POLICIES = ("in_sample", "out_of_fold")


DYNAMICS_TRAININGS = ("trajectory", "one_step")


EXECUTIONS = ("open_loop", "closed_loop")


# The fine-tune of a run folder written before these fields existed (OnlineConfig.from_dict).
LEGACY_FINETUNE = {"dynamics_epochs_per_iteration": 0.0, "dynamics_repeat": 1,
                   "dynamics_training": "one_step", "dynamics_trajectory_window": 100,
                   "mde_epochs_per_iteration": 0.0}


EMPTY_PLANS = ("recovery", "use_attempt")


# The online phase as the v2 study ran it (docs/results/online_rope_v2, online_water_v2; the code
# before issue 25), as OnlineConfig fields: 2 one-step passes per dynamics fine-tune, one-step MDE
# labels on a 16^3 crop at 5 cm, the "in a row" stop rule with a 5 s plan limit, 3 attempts of a
# 120 s episode, the closest node including the start, an empty plan using up its attempt.
# experiments/online_study.py pins it (its commands regenerate that study), and
# experiments/online_probe.py starts from it.
V2_ONLINE_PHASE = {
    **LEGACY_FINETUNE,
    "mde_labels": "one_step", "mde_crop_size": 16, "mde_crop_resolution": 0.05,
    "planner_not_progressing": "in_a_row", "planner_closest_node": "with_root", "empty_plan": "use_attempt",
    "planner_time_limit_s": 5.0, "episode_time_limit_s": 120.0, "attempts_per_episode": 3,
}


class RunError(UserError, RuntimeError):
    """A run folder is missing, corrupt or belongs to another configuration (names the file)."""


def field_name(field: str) -> str:
    """An OnlineConfig field as errors name it for Python callers (the command line names the
    flag instead, :func:`focus_drake.commands.arguments.online_names`)."""
    return f"OnlineConfig.{field}"


@dataclass
class OnlineConfig:
    """Every hyperparameter of an online run (saved as the run's config.json)."""

    method: str = "focus"
    # the engine bay whose tasks have free-space paths (docs/scenarios.md); target_rope and
    # target_rope_soft are the bays of the earlier studies
    scenario: str = "target_rope_bay2"
    # the source-pretrained dynamics model: a checkpoint file or a shipped model's name;
    # "" = the shipped model of the scenario's domain (source_rope / source_watering)
    pretrained: str = ""
    iterations: int = 20
    episodes_per_iteration: int = 10
    attempts_per_episode: int = 4  # plan-then-execute cycles per episode (the original's 4)
    # a safety cap (the original's total_timeout was 99,999 s): 4 attempts of normal plans
    # and their execution stay well below it (docs/online.md)
    episode_time_limit_s: float = 1800.0
    max_actions_per_plan: int = 30  # execution stops after this many actions of one plan
    seed: int = 0
    # what an attempt does with a plan that has no action (the planner added no edge):
    # "recovery" executes one random feasible action (the original's random recovery policy);
    # "use_attempt" executes nothing and the attempt is used up (before issue 25)
    empty_plan: str = "recovery"
    # planner (focus_drake.planning.rrt.PlannerConfig fields); the time limit is a safety cap
    # well above a normal plan's time, so that the extension budget ends growth (docs/online.md)
    planner_time_limit_s: float = 300.0
    planner_max_extensions: int = 1600
    # "not progressing": "first_extensions" (the original) stops only when the first
    # planner_not_progressing_extensions extensions all added nothing; "in_a_row" (before
    # issue 25) stops after that many rejected extensions in a row
    planner_not_progressing: str = "first_extensions"
    planner_not_progressing_extensions: int = 128
    # the end of a plan that misses the goal: "tree" (the original) the closest added node,
    # "with_root" (before issue 25) the closest node including the start
    planner_closest_node: str = "tree"
    planner_num_candidates: int = 64
    # candidates of an extension toward a random target: None = all planner_num_candidates
    # (kept by measurement, docs/online.md); 1 = the original's one random control
    planner_random_target_candidates: int | None = None
    # rounds of E extensions (planning.rrt; docs/planning.md) and shortcut tries per batch; a run
    # folder written before these existed was planned with 1 and 1 (the sequential planner)
    planner_extensions_per_round: int = 16
    planner_smoothing_parallel: int = 8
    planner_random_accepts: bool = True
    planner_smoothing_tries: int = 25
    planner_max_steps: int = 1  # a sampled action is applied for U{1..max_steps} model steps
    # None: the pre-trained checkpoint's calibrated d_max (the domain's for an old checkpoint);
    # resolved once when the run starts and recorded in config.json ("thresholds") and
    # report.txt; the run's episodes and fine-tunes get it as a float (run_folder.run_config)
    # while config.json's "config" keeps None (what --resume compares)
    d_max: float | None = None
    # dynamics fine-tuning, on all data so far (docs/online.md "The fine-tune"): epochs at
    # iteration i = int(dynamics_epochs + i * dynamics_epochs_per_iteration), each over the data
    # repeated dynamics_repeat times (the original's script: 2 + int(0.25) i = 2 at every
    # iteration, repeat 100; docs/online.md "The fine-tune"); a run folder written before these
    # fields existed trained 2 epochs, no repeat, one-step
    dynamics_epochs: int = 2
    dynamics_epochs_per_iteration: float = 0.0
    dynamics_repeat: int = 100
    # "trajectory": each episode one example, rolled out open loop from its first state, loss
    # over every step, FOCUS weight = product of consecutive masks (the original); "one_step":
    # every transition alone
    dynamics_training: str = "trajectory"
    dynamics_trajectory_window: int = 100  # trajectory: longest example (the original's 100)
    dynamics_batch_size: int = 32
    dynamics_lr: float = 1e-3
    phi: str = "0.5j"
    # FOCUS's step counter j: "fine_tune" restarts it at 0 in every iteration's fine-tune (the
    # original code); "global" counts every fine-tuning step of the run (the paper's "global step")
    phi_counter: str = "fine_tune"
    gamma: float | None = None  # None: the pre-trained checkpoint's calibrated gamma (resolved as d_max)
    # execution: "open_loop" runs a plan's first max_actions_per_plan actions, then replans (the
    # original); "closed_loop" replans after every closed_loop_every actions, or as soon as the
    # observed state is more than closed_loop_deviation from the plan (None: the run's gamma),
    # within the same action budget (attempts_per_episode x max_actions_per_plan actions)
    execution: str = "open_loop"
    closed_loop_every: int = 5
    closed_loop_deviation: float | None = None
    # MDE: int(base + i * mde_epochs_per_iteration) epochs at iteration i, base
    # mde_epochs_initial from scratch (the first fine-tune), mde_epochs fine-tuning after that
    # (the original's script: 10 + int(0.25) i = 10 at every iteration); 0 per iteration: a
    # constant count
    mde_epochs_initial: int = 10
    mde_epochs: int = 10
    mde_epochs_per_iteration: float = 0.0
    mde_lr: float = 5e-4
    # MDE labels (docs/online.md, "The MDE"): "open_loop" = the error of each episode's open-loop
    # rollout from its first state under the model just fine-tuned, with the previous step's
    # error as an input (the original's make_mde_dataset(step=999)); "one_step" = each
    # transition predicted from its observed state, no previous-error input (the earlier code)
    mde_labels: str = "open_loop"
    # which model labels an episode: "in_sample" = the model fine-tuned on it (the original);
    # "out_of_fold" = a model fine-tuned the same way without the episode's fold
    mde_label_policy: str = "in_sample"
    mde_label_folds: int = 2  # out_of_fold: episodes split into this many folds
    # the voxel crop around the rope centroid: mde_crop_size^3 voxels of mde_crop_resolution m
    mde_crop_size: int = 32
    mde_crop_resolution: float = 0.025
    mde_output: str = "softplus"  # "softplus" or "linear" (learning.mde.config.MDEConfig.output)
    # evaluation-style execution (used by focus_drake.runs.online.evaluate.evaluate_run)
    replan_error: float = 0.25
    async_finetune: bool = False
    torch_threads: int = 1
    # the networks' precision when planning and evaluating (learning.precision): "fp32", or
    # "bf16", used only where the CPU has native bf16 (else fp32); what was detected and used
    # is recorded in config.json ("inference"); the accuracy behind the default: docs/learning.md
    inference_precision: str = "fp32"

    def validate(self, name=None) -> "OnlineConfig":
        """Every field in range and every choice known (InputError naming the field).
        ``name``: field -> what the user calls it in messages (the command line passes the
        flag, e.g. ``--episodes-per-iteration``); default ``OnlineConfig.<field>``."""
        name = name or field_name
        if self.method not in METHODS:
            raise InputError(f"{name('method')}: unknown method '{self.method}'; known: "
                             f"{', '.join(sorted(METHODS))}")
        for field in ("iterations", "episodes_per_iteration", "attempts_per_episode",
                      "max_actions_per_plan", "planner_num_candidates", "planner_max_steps",
                      "planner_extensions_per_round", "planner_smoothing_parallel",
                      "planner_not_progressing_extensions"):
            if getattr(self, field) < 1:
                raise InputError(f"{name(field)}: must be >= 1, got {getattr(self, field)}")
        for field in ("episode_time_limit_s", "planner_time_limit_s"):
            if getattr(self, field) <= 0:
                raise InputError(f"{name(field)}: must be > 0, got {getattr(self, field)}")
        if not self.pretrained:
            raise InputError(f"{name('pretrained')}: the pre-trained dynamics checkpoint is required "
                             "(a shipped name like source_rope, or focus-drake pretrain --data DIR --out model.pt)")
        if self.phi_counter not in PHI_COUNTERS:
            raise InputError(f"{name('phi_counter')}: unknown '{self.phi_counter}'; known: "
                             f"{', '.join(PHI_COUNTERS)}")
        if self.dynamics_training not in DYNAMICS_TRAININGS:
            raise InputError(f"{name('dynamics_training')}: unknown '{self.dynamics_training}'; known: "
                             f"{', '.join(DYNAMICS_TRAININGS)}")
        from focus_drake.planning.rrt import CLOSEST_NODE_RULES, NOT_PROGRESSING_RULES

        for field, known in (("empty_plan", EMPTY_PLANS), ("planner_not_progressing", NOT_PROGRESSING_RULES),
                             ("planner_closest_node", CLOSEST_NODE_RULES)):
            if getattr(self, field) not in known:
                raise InputError(f"{name(field)}: unknown '{getattr(self, field)}'; known: {', '.join(known)}")
        if self.execution not in EXECUTIONS:
            raise InputError(f"{name('execution')}: unknown '{self.execution}'; known: "
                             f"{', '.join(EXECUTIONS)}")
        from focus_drake.learning.precision import PRECISIONS

        for field, known in (("mde_labels", MDE_LABELS), ("mde_label_policy", MDE_LABEL_POLICIES),
                             ("mde_output", ("softplus", "linear")),
                             ("inference_precision", PRECISIONS)):
            if getattr(self, field) not in known:
                raise InputError(f"{name(field)}: unknown '{getattr(self, field)}'; known: "
                                 f"{', '.join(known)}")
        if self.mde_crop_size < 4 or self.mde_crop_size % 4:
            raise InputError(f"{name('mde_crop_size')}: must be a multiple of 4 (the first patch "
                             f"convolution's factor), got {self.mde_crop_size}")
        if self.closed_loop_every < 1:
            raise InputError(f"{name('closed_loop_every')}: must be >= 1, got {self.closed_loop_every}")
        for field in ("gamma", "d_max", "closed_loop_deviation"):
            if getattr(self, field) is not None and not getattr(self, field) > 0:
                raise InputError(f"{name(field)}: must be > 0 (or not given), got {getattr(self, field)}")
        from focus_drake.checks.inputs import check_online_config

        check_online_config(self, name=name, files=False)  # every field's range and phi
        return self

    @staticmethod
    def from_dict(d: dict) -> "OnlineConfig":
        known = {f.name for f in fields(OnlineConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"OnlineConfig: unknown fields {unknown}")
        # Runs recorded before the batched planner used its sequential form (E = 1, one
        # shortcut try at a time), which these settings reproduce bit for bit; runs recorded
        # before issue 25 used the "in a row" stop rule, the closest node including the start
        # and no recovery action.
        legacy = {"planner_extensions_per_round": 1, "planner_smoothing_parallel": 1,
                  "planner_not_progressing": "in_a_row", "planner_closest_node": "with_root",
                  "empty_plan": "use_attempt",
                  # ... and before the open-loop MDE, with one-step labels on a 16^3 crop at 5 cm
                  "mde_labels": "one_step", "mde_crop_size": 16, "mde_crop_resolution": 0.05}
        # Runs recorded before the fine-tune budget fields fine-tuned one-step, a constant number
        # of epochs, without repeats.
        legacy.update(LEGACY_FINETUNE)
        # Run folders written before calibration stored 0.0 for "the domain's": not given (None).
        d = {**d, **{k: None for k in ("gamma", "d_max") if d.get(k) in (0, 0.0)}}
        return OnlineConfig(**{**{k: v for k, v in legacy.items() if k not in d}, **d})

    def mde_config(self):
        """The :class:`focus_drake.learning.mde.config.MDEConfig` of this run's MDE."""
        from focus_drake.learning.mde.config import MDEConfig, patch_levels_for

        return MDEConfig(lr=self.mde_lr, previous_error_input=self.mde_labels == "open_loop",
                         output=self.mde_output, patch_levels=patch_levels_for(self.mde_crop_size))

    def dynamics_epochs_at(self, iteration: int) -> int:
        """Dynamics fine-tuning epochs after ``iteration`` (0-based): int(2 + 0.25 i) by
        default, truncated as the original (online_rope_sim.py:216-217)."""
        return int(self.dynamics_epochs + iteration * self.dynamics_epochs_per_iteration)

    def mde_epochs_at(self, iteration: int, from_scratch: bool) -> int:
        """MDE epochs after ``iteration``: the base of a first (from scratch) or a later
        training, plus ``mde_epochs_per_iteration`` per iteration, truncated."""
        base = self.mde_epochs_initial if from_scratch else self.mde_epochs
        return int(base + iteration * self.mde_epochs_per_iteration)

    @property
    def finetune_method(self) -> str:
        return METHODS[self.method][0]

    @property
    def uses_mde(self) -> bool:
        return METHODS[self.method][1]


def planner_config(cfg: OnlineConfig, evaluation: bool = False, time_limit_s: float | None = None):
    from focus_drake.planning.rrt import PlannerConfig

    return PlannerConfig(
        num_candidates=cfg.planner_num_candidates,
        random_target_candidates=cfg.planner_random_target_candidates,
        extensions_per_round=cfg.planner_extensions_per_round,
        smoothing_parallel=cfg.planner_smoothing_parallel,
        max_extensions=cfg.planner_max_extensions,
        time_limit_s=cfg.planner_time_limit_s if time_limit_s is None else time_limit_s,
        not_progressing=cfg.planner_not_progressing,
        not_progressing_extensions=cfg.planner_not_progressing_extensions,
        closest_node=cfg.planner_closest_node,
        random_accepts=cfg.planner_random_accepts and not evaluation,
        smoothing_tries=cfg.planner_smoothing_tries,
        d_max=cfg.d_max,  # the run's resolved float (run_folder.run_config); needed with an MDE
    )


def default_pretrained_for(scenario: str) -> str:
    """The shipped source model of a scenario's domain (``target_rope`` -> ``source_rope``)."""
    import yaml

    from focus_drake.checks.fields import load_yaml, yaml_problem
    from focus_drake.paths import default_pretrained, resolve_scenario_path

    try:
        path = resolve_scenario_path(scenario)
        data = load_yaml(path.read_text())
    except (FileNotFoundError, yaml.YAMLError) as exc:
        raise RunError(f"cannot read scenario {scenario}: {yaml_problem(exc)}") from None
    domain = data.get("domain", "rope") if isinstance(data, dict) else "rope"
    try:
        return default_pretrained(domain)
    except KeyError as exc:
        raise RunError(f"{path}: field 'domain': {exc.args[0]}") from None
