"""The FOCUS online-learning loop (paper Sec. III-C) and its baselines.

One run = ``iterations`` x ``episodes_per_iteration`` episodes in the target scene. An episode
resets the scene to a task's start, then plans (kinodynamic RRT over the learned dynamics,
constrained by the MDE) and executes the plan open loop, repeatedly, until the goal is reached
or its attempt/time limit runs out; when no plan reaches the goal the plan ending closest to it
is executed. After each iteration's episodes the dynamics model is fine-tuned with the method's
loss on ALL target data so far (starting from the previous iteration's model), the MDE's labels
are recomputed with the new model and the MDE is fine-tuned (trained from scratch after the
first iteration; iteration 0 plans without an MDE since there is no target data yet).

Methods: ``focus`` (FOCUS loss + MDE), ``all_data`` (unweighted fine-tuning + MDE) and
``all_data_no_mde`` (unweighted fine-tuning, no MDE in planning).

Run folder (everything needed to regenerate or resume the run)::

    config.json                 every hyperparameter (OnlineConfig) + package versions
    data/traj_NNNNNN.npz        episode N's executed transitions (focus_drake.data format) with
                                per-transition planned_next, model_next, plan_error, attempt
    plans/plans_NNNNNN.npz      episode N's plans: trees (reference points, parents, MDE errors),
                                actions, predicted states (focus_drake.plan_records; for replays)
    episodes/episode_NNNNNN.json  episode N's metrics (written after its data: marks it done)
    models/dynamics_III.pt, models/mde_III.pt   the models after iteration III's fine-tuning
    iterations/iteration_III.json  fine-tuning metrics (losses, weights, fraction < gamma, MDE)
    metrics.csv, iterations.csv, report.txt

Crash safety: every file is written atomically, an episode counts once its json exists, so
after a kill -9 anywhere ``resume=True`` redoes at most the interrupted episode (or
fine-tuning) with the same random stream and models, producing the same data as an
uninterrupted run (episode N always uses the random generator ``[seed, N]``).

Asynchronous fine-tuning (``async_finetune``): iteration i's fine-tuning runs in a background
process while iteration i+1's episodes run with the models of iteration i-1 (the most recent
finished ones), as the paper suggests; the result is deterministic too.
"""


import json
import os
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from focus_drake.data import (
    atomic_save_npz,
    atomic_write_bytes,
    atomic_write_json,
    load_transitions,
    package_versions,
    save_trajectory,
    trajectories_to_transitions,
)
from focus_drake.errors import InputError, UserError
from focus_drake.evaluation import finite_mean
from focus_drake.locks import FolderLock
from focus_drake.planning.problem import PlanningProblem  # noqa: F401 - re-exported (was defined here)
from focus_drake.threads import use_thread_policy

METHODS = {
    # name: (dynamics fine-tuning method, plan with the MDE)
    "focus": ("focus", True),
    "all_data": ("all_data", True),
    "all_data_no_mde": ("all_data", False),
}


PHI_COUNTERS = ("fine_tune", "global")
EXECUTIONS = ("open_loop", "closed_loop")


class RunError(UserError, RuntimeError):
    """A run folder is missing, corrupt or belongs to another configuration (names the file)."""


@dataclass
class OnlineConfig:
    """Every hyperparameter of an online run (saved as the run's config.json)."""

    method: str = "focus"
    scenario: str = "target_rope"
    # the source-pretrained dynamics model: a checkpoint file or a shipped model's name;
    # "" = the shipped model of the scenario's domain (source_rope / source_watering)
    pretrained: str = ""
    iterations: int = 20
    episodes_per_iteration: int = 10
    attempts_per_episode: int = 3  # plan-then-execute cycles per episode (original: 4)
    episode_time_limit_s: float = 120.0
    max_actions_per_plan: int = 30  # execution stops after this many actions of one plan
    seed: int = 0
    # planner (focus_drake.planning.rrt.PlannerConfig fields)
    planner_time_limit_s: float = 5.0
    planner_max_extensions: int = 1600
    planner_num_candidates: int = 64
    # rounds of E extensions (planning.rrt; docs/planning.md) and shortcut tries per batch; a run
    # folder written before these existed was planned with 1 and 1 (the sequential planner)
    planner_extensions_per_round: int = 16
    planner_smoothing_parallel: int = 8
    planner_random_accepts: bool = True
    planner_smoothing_tries: int = 25
    planner_max_steps: int = 1  # a sampled action is applied for U{1..max_steps} model steps
    # None: the pre-trained checkpoint's calibrated d_max (the domain's for an old checkpoint);
    # resolved once per run and recorded in config.json ("thresholds") and report.txt
    d_max: float | None = None
    # dynamics fine-tuning
    dynamics_epochs: int = 2  # per iteration, on all data so far (original: 2)
    dynamics_batch_size: int = 32
    dynamics_lr: float = 1e-3
    phi: str = "0.5j"
    # FOCUS's step counter j: "fine_tune" restarts it at 0 in every iteration's fine-tune (the
    # original code); "global" counts every fine-tuning step of the run (the paper's "global step")
    phi_counter: str = "fine_tune"
    gamma: float | None = None  # None: the pre-trained checkpoint's calibrated gamma (as d_max)
    # execution: "open_loop" runs a plan's first max_actions_per_plan actions, then replans (the
    # original); "closed_loop" replans after every closed_loop_every actions, or as soon as the
    # observed state is more than closed_loop_deviation from the plan (None: the run's gamma),
    # within the same action budget (attempts_per_episode x max_actions_per_plan actions)
    execution: str = "open_loop"
    closed_loop_every: int = 5
    closed_loop_deviation: float | None = None
    # MDE
    mde_epochs_initial: int = 10  # from scratch after the first iteration
    mde_epochs: int = 10  # fine-tuning after later iterations
    mde_lr: float = 5e-4
    # evaluation-style execution (used by focus_drake.online.evaluate_run)
    replan_error: float = 0.25
    async_finetune: bool = False
    torch_threads: int = 1

    def validate(self) -> "OnlineConfig":
        if self.method not in METHODS:
            raise InputError(f"OnlineConfig.method: unknown method '{self.method}'; known: {sorted(METHODS)}")
        for name in ("iterations", "episodes_per_iteration", "attempts_per_episode",
                     "max_actions_per_plan", "planner_num_candidates", "planner_max_steps",
                     "planner_extensions_per_round", "planner_smoothing_parallel"):
            if getattr(self, name) < 1:
                raise InputError(f"OnlineConfig.{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("episode_time_limit_s", "planner_time_limit_s"):
            if getattr(self, name) <= 0:
                raise InputError(f"OnlineConfig.{name}: must be > 0")
        if not self.pretrained:
            raise InputError("OnlineConfig.pretrained: the pre-trained dynamics checkpoint is required "
                             "(a shipped name like source_rope, or focus-drake pretrain --data DIR --out model.pt)")
        if self.phi_counter not in PHI_COUNTERS:
            raise InputError(f"OnlineConfig.phi_counter: unknown '{self.phi_counter}'; known: {list(PHI_COUNTERS)}")
        if self.execution not in EXECUTIONS:
            raise InputError(f"OnlineConfig.execution: unknown '{self.execution}'; known: {list(EXECUTIONS)}")
        if self.closed_loop_every < 1:
            raise InputError(f"OnlineConfig.closed_loop_every: must be >= 1, got {self.closed_loop_every}")
        for name in ("gamma", "d_max", "closed_loop_deviation"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise InputError(f"OnlineConfig.{name}: must be > 0 (or not given), got {getattr(self, name)}")
        from focus_drake.input_checks import check_online_config

        check_online_config(self, files=False)  # every field's range and phi
        return self

    @staticmethod
    def from_dict(d: dict) -> "OnlineConfig":
        known = {f.name for f in fields(OnlineConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"OnlineConfig: unknown fields {unknown}")
        # Runs recorded before the batched planner used its sequential form (E = 1, one
        # shortcut try at a time), which these settings reproduce bit for bit.
        legacy = {"planner_extensions_per_round": 1, "planner_smoothing_parallel": 1}
        # Run folders written before calibration stored 0.0 for "the domain's": not given (None).
        d = {**d, **{k: None for k in ("gamma", "d_max") if d.get(k) in (0, 0.0)}}
        return OnlineConfig(**{**{k: v for k, v in legacy.items() if k not in d}, **d})

    @property
    def finetune_method(self) -> str:
        return METHODS[self.method][0]

    @property
    def uses_mde(self) -> bool:
        return METHODS[self.method][1]


# ------------------------------------------------------------------------------------------
# planning set-up
# ------------------------------------------------------------------------------------------

def planning_problem(env, max_steps: int = 1) -> PlanningProblem:
    """The planning problem of an environment (``Environment.planning_problem``)."""
    return env.planning_problem(max_steps=max_steps)


def planner_config(cfg: OnlineConfig, evaluation: bool = False, time_limit_s: float | None = None):
    from focus_drake.planning.rrt import PlannerConfig

    return PlannerConfig(
        num_candidates=cfg.planner_num_candidates,
        extensions_per_round=cfg.planner_extensions_per_round,
        smoothing_parallel=cfg.planner_smoothing_parallel,
        max_extensions=cfg.planner_max_extensions,
        time_limit_s=cfg.planner_time_limit_s if time_limit_s is None else time_limit_s,
        random_accepts=cfg.planner_random_accepts and not evaluation,
        smoothing_tries=cfg.planner_smoothing_tries,
        d_max=cfg.d_max,  # None: the dynamics checkpoint's calibrated d_max (planning.rrt.plan)
    )


# ------------------------------------------------------------------------------------------
# models
# ------------------------------------------------------------------------------------------
@dataclass
class Models:
    dynamics: object
    mde: object = None  # None: plan without an MDE

    def predict(self, states, actions):
        return self.dynamics.predict(states, actions)


def _load_dynamics(path, domain, hidden=None):
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.paths import resolve_model_path

    try:
        path = resolve_model_path(path)
    except FileNotFoundError as exc:
        raise RunError(f"dynamics {exc}") from None
    try:
        return load_dynamics(path, domain, hidden=hidden)
    except Exception as exc:  # noqa: BLE001 - name the file whatever torch raised
        raise RunError(f"cannot load dynamics checkpoint {path}: {exc}") from exc


def _load_mde(path, domain):
    from focus_drake.learning.mde import ModelDeviationEstimator

    path = Path(path)
    if not path.exists():
        raise RunError(f"MDE checkpoint not found: {path}")
    try:
        return ModelDeviationEstimator.load(path, domain)
    except Exception as exc:  # noqa: BLE001
        raise RunError(f"cannot load MDE checkpoint {path}: {exc}") from exc


# ------------------------------------------------------------------------------------------
# one episode
# ------------------------------------------------------------------------------------------
def run_episode(env, models: Models, task, rng: np.random.Generator, cfg: OnlineConfig,
                problem: PlanningProblem, evaluation: bool = False, plan_time_limit_s=None,
                on_plan=None):
    """Plan and execute until the goal is reached or the limits run out.

    Returns (trajectory dict for ``save_trajectory``, metrics dict). With ``evaluation`` the
    planner makes no random accepts and execution stops to replan as soon as the observed
    state deviates from the plan by more than ``cfg.replan_error``.

    ``cfg.execution == "closed_loop"``: a plan runs for at most ``cfg.closed_loop_every``
    actions, or until the observed state is more than ``cfg.closed_loop_deviation`` (None: the
    run's gamma) from the planned one, then the planner starts again from the observed state;
    the episode's action budget is the open loop's (attempts x max_actions_per_plan), and the
    number of plans is at most that budget / closed_loop_every.
    """
    from focus_drake.planning.rrt import plan as rrt_plan

    domain = env.domain
    pcfg = planner_config(cfg, evaluation, plan_time_limit_s)
    t_start = time.perf_counter()
    state = env.reset_to_task(task)
    states, actions, contact, planned, attempt_of, plan_err = [state], [], [], [], [], []
    plans, plans_reaching, plan_seconds, sim_seconds = 0, 0, 0.0, 0.0
    plan_records = []
    goal = np.asarray(task.goal, float)
    success = bool(domain.goal_reached(state[None], goal)[0])
    budget = cfg.attempts_per_episode * cfg.max_actions_per_plan  # actions per episode
    if cfg.execution == "closed_loop":
        per_plan = min(cfg.closed_loop_every, cfg.max_actions_per_plan)
        max_plans = -(-budget // per_plan)
        deviation_limit = closed_loop_deviation(cfg, models)
    else:
        per_plan, max_plans, deviation_limit = cfg.max_actions_per_plan, cfg.attempts_per_episode, None
    for attempt in range(max_plans):
        if success or time.perf_counter() - t_start > cfg.episode_time_limit_s or len(actions) >= budget:
            break
        t0 = time.perf_counter()
        p = rrt_plan(state, goal, models.dynamics, models.mde, problem.feasible,
                     problem.sample_actions, domain, pcfg, rng, projection=problem.projection,
                     sample_target=problem.sample_target, action_norm=problem.action_norm)
        plan_seconds += time.perf_counter() - t0
        plans += 1
        plans_reaching += int(p.reached_goal)
        plan_records.append({"reached_goal": bool(p.reached_goal), "goal_distance": float(p.goal_distance),
                             "length": int(len(p.actions)), "seconds": round(p.stats.planning_seconds, 3),
                             "extensions": int(p.stats.extensions), "tree_size": int(p.stats.tree_size),
                             "stop_reason": p.stats.stop_reason})
        if on_plan is not None:
            on_plan(p, state)
        if len(p.actions) == 0:
            continue
        t0 = time.perf_counter()
        for i, action in enumerate(p.actions[: min(per_plan, budget - len(actions))]):
            tr = env.step(action)
            if not tr.feasible:
                break
            states.append(tr.next_state)
            actions.append(tr.action)
            contact.append(tr.contact)
            planned.append(p.states[i + 1])
            attempt_of.append(attempt)
            deviation = float(domain.distance(p.states[i + 1][None], tr.next_state[None])[0])
            plan_err.append(deviation)
            state = tr.next_state
            if bool(domain.goal_reached(state[None], goal)[0]):
                break
            if evaluation and deviation > cfg.replan_error:
                break
            if deviation_limit is not None and deviation > deviation_limit:
                break
        sim_seconds += time.perf_counter() - t0
        success = bool(domain.goal_reached(state[None], goal)[0])
    n = len(actions)
    S = domain.state_dim
    states_arr = np.array(states).reshape(-1, S)
    actions_arr = np.array(actions).reshape(n, domain.action_dim)
    # One batched call for the model's one-step predictions along the executed actions.
    model_next = models.predict(states_arr[:-1], actions_arr) if n else np.zeros((0, S))
    model_error = domain.distance(model_next, states_arr[1:]) if n else np.zeros(0)
    traj = {
        "states": states_arr, "actions": actions_arr, "contact": np.array(contact, dtype=bool),
        "planned_next": np.array(planned).reshape(n, S), "model_next": np.asarray(model_next).reshape(n, S),
        "plan_error": np.array(plan_err, dtype=float), "attempt": np.array(attempt_of, dtype=np.int64),
    }
    metrics = {
        "task": task.name, "success": success, "plans": plans, "plans_reaching_goal": plans_reaching,
        "final_goal_distance": float(domain.goal_distance(state[None], goal)[0]),
        "transitions": n, "contact_transitions": int(np.sum(contact)),
        "model_error": float(np.mean(model_error)) if n else float("nan"),
        "planning_seconds": round(plan_seconds, 3), "sim_seconds": round(sim_seconds, 3),
        "episode_seconds": round(time.perf_counter() - t_start, 3), "plan_records": plan_records,
    }
    return traj, metrics


def closed_loop_deviation(cfg: OnlineConfig, models: Models) -> float:
    """The deviation from the plan that makes closed-loop execution replan: the configured
    value, else the run's gamma (the flag's, else the dynamics checkpoint's calibrated one)."""
    if cfg.closed_loop_deviation is not None:
        return float(cfg.closed_loop_deviation)
    if cfg.gamma is not None:
        return float(cfg.gamma)
    from focus_drake.learning.thresholds import model_gamma

    return float(model_gamma(models.dynamics, models.dynamics.domain))


def online_episode(env, models: Models, tasks, problem: PlanningProblem, cfg: OnlineConfig, k: int):
    """Online episode k: task ``k mod #tasks``, random stream ``[seed, k]``. Returns
    (trajectory, metrics, plans) - the plans are recorded for replays."""
    rng = np.random.default_rng([cfg.seed, k])
    plans = []
    traj, metrics = run_episode(env, models, tasks[k % len(tasks)], rng, cfg, problem,
                                on_plan=lambda p, _state: plans.append(p))
    return traj, metrics, plans


def eval_episode(env, models: Models, tasks, problem: PlanningProblem, cfg: OnlineConfig, iteration: int,
                 e: int, plan_time_limit_s: float):
    """Evaluation episode e of ``iteration``'s frozen models: random stream [seed, 7919, it, e].
    Returns (trajectory, metrics, plans)."""
    rng = np.random.default_rng([cfg.seed, 7919, iteration, e])
    plans = []
    traj, metrics = run_episode(env, models, tasks[e % len(tasks)], rng, cfg, problem, evaluation=True,
                                plan_time_limit_s=plan_time_limit_s,
                                on_plan=lambda p, _state: plans.append(p))
    return traj, metrics, plans


# ------------------------------------------------------------------------------------------
# fine-tuning after an iteration (a plain function so a background process can run it)
# ------------------------------------------------------------------------------------------
def _paths(run_dir: Path):
    return {
        "config": run_dir / "config.json", "data": run_dir / "data", "episodes": run_dir / "episodes",
        "models": run_dir / "models", "iterations": run_dir / "iterations",
    }


def dynamics_path(run_dir: Path, iteration: int) -> Path:
    return Path(run_dir) / "models" / f"dynamics_{iteration:03d}.pt"


def mde_path(run_dir: Path, iteration: int) -> Path:
    return Path(run_dir) / "models" / f"mde_{iteration:03d}.pt"


def iteration_done(run_dir: Path, iteration: int) -> bool:
    return (Path(run_dir) / "iterations" / f"iteration_{iteration:03d}.json").exists()


def _episode_transitions(run_dir: Path, num_episodes: int):
    from focus_drake.data import load_trajectory, trajectory_path

    trajs = [load_trajectory(trajectory_path(Path(run_dir) / "data", k)) for k in range(num_episodes)]
    trajs = [t for t in trajs if t["actions"].shape[0] > 0]
    if not trajs:
        return None
    keep = ("states", "actions", "contact")
    return trajectories_to_transitions([{k: t[k] for k in keep} for t in trajs])


def finetune_iteration(run_dir, iteration: int, progress: bool = False) -> dict:
    """Fine-tune the dynamics and the MDE after ``iteration``'s episodes; writes
    models/dynamics_III.pt, models/mde_III.pt and iterations/iteration_III.json."""
    from focus_drake.domains import get_domain
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.mde import MDEConfig, MDEDataset, ModelDeviationEstimator
    from focus_drake.learning.thresholds import model_d_max, model_gamma
    from focus_drake.learning.trainer import TrainConfig, fine_tune

    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    use_thread_policy(cfg.torch_threads)
    t0 = time.time()
    n_episodes = (iteration + 1) * cfg.episodes_per_iteration
    transitions = _episode_transitions(run_dir, n_episodes)
    prev = dynamics_path(run_dir, iteration - 1) if iteration > 0 else Path(cfg.pretrained)
    model = _load_dynamics(prev, None)
    domain = model.domain
    # every fine-tuned checkpoint carries the pre-trained model's calibrated thresholds
    gamma = model_gamma(model, domain) if cfg.gamma is None else cfg.gamma
    d_max = model_d_max(model, domain) if cfg.d_max is None else cfg.d_max
    record = {"iteration": iteration, "episodes": n_episodes,
              "transitions": 0 if transitions is None else len(transitions)}
    if transitions is not None:
        j0 = phi_steps_before(run_dir, iteration) if cfg.phi_counter == "global" else 0
        tc = TrainConfig(epochs=cfg.dynamics_epochs, batch_size=cfg.dynamics_batch_size,
                         lr=cfg.dynamics_lr, phi=cfg.phi, gamma=gamma,
                         seed=cfg.seed * 1000 + iteration, phi_step_offset=j0)
        model, history = fine_tune(model, transitions, cfg.finetune_method, domain, tc, progress=progress)
        # fine-tuning steps of the run so far (the global phi counter of the next iteration)
        record["phi_steps_total"] = phi_steps_before(run_dir, iteration) + int(history.steps)
        record["phi_step_offset"] = int(j0)
        last = history.epochs[-1]
        record["dynamics"] = {k: last[k] for k in ("train_loss", "train_mean_error", "fraction_below_gamma",
                                                   "mean_weight", "phi", "step") if k in last}
        # Per-epoch weight histograms and fractions below gamma (the paper's Fig. 7).
        record["dynamics_history"] = [
            {k: e.get(k) for k in ("step", "train_loss", "train_mean_error", "fraction_below_gamma",
                                   "mean_weight", "weight_hist")} for e in history.epochs]
        record["fraction_below_gamma"] = float(
            np.mean(domain.distance(model.predict(transitions.states, transitions.actions),
                                    transitions.next_states) < gamma))
        record["gamma"] = float(gamma)
    save_dynamics(model, dynamics_path(run_dir, iteration), {"iteration": iteration, "method": cfg.method})
    if cfg.uses_mde and transitions is not None:
        prev_mde = mde_path(run_dir, iteration - 1)
        first = not prev_mde.exists()
        if first:
            mde = ModelDeviationEstimator(domain, MDEConfig(lr=cfg.mde_lr), scene=_scene_grid(cfg),
                                          seed=cfg.seed)
        else:
            mde = _load_mde(prev_mde, domain)
        # Labels from the CURRENT (just fine-tuned) dynamics model.
        dataset = MDEDataset.from_transitions(transitions, domain, model.predict)
        hist = mde.train(dataset, epochs=cfg.mde_epochs_initial if first else cfg.mde_epochs,
                         seed=cfg.seed * 1000 + iteration, from_scratch=first, progress=progress)
        predicted = mde.predict_error(dataset.states, dataset.actions, dataset.predicted_next)
        record["mde"] = {
            "train_loss": float(hist["train_loss"][-1]) if hist.get("train_loss") else float("nan"),
            "label_mean": float(dataset.labels.mean()),
            "accuracy_at_d_max": float(np.mean((predicted < d_max) == (dataset.labels < d_max))),
            "from_scratch": first,
        }
        mde.save(mde_path(run_dir, iteration), {"iteration": iteration, "method": cfg.method})
    record["seconds"] = round(time.time() - t0, 2)
    atomic_write_json(run_dir / "iterations" / f"iteration_{iteration:03d}.json", record)
    return record


_SCENE_GRIDS = {}


def phi_steps_before(run_dir, iteration: int) -> int:
    """Fine-tuning steps taken by the iterations before ``iteration`` (from their records)."""
    if iteration <= 0:
        return 0
    path = Path(run_dir) / "iterations" / f"iteration_{iteration - 1:03d}.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RunError(f"the global phi counter needs {path}: {exc}") from None
    if "phi_steps_total" not in record:
        if "dynamics" not in record:  # an iteration without data: no steps, none before it either
            return phi_steps_before(run_dir, iteration - 1)
        raise RunError(f"{path}: field 'phi_steps_total' missing (written before the global phi counter)")
    return int(record["phi_steps_total"])


def _scene_grid(cfg: OnlineConfig):
    """The voxel grid of the static target scene (cached on disk by focus_drake.voxels)."""
    if cfg.scenario not in _SCENE_GRIDS:
        from focus_drake.runs.registry import make_environment

        env = make_environment(cfg.scenario)
        _SCENE_GRIDS[cfg.scenario] = env.scene_voxels()  # None: a scene without obstacles
    return _SCENE_GRIDS[cfg.scenario]


# ------------------------------------------------------------------------------------------
# the run
# ------------------------------------------------------------------------------------------
def default_pretrained_for(scenario: str) -> str:
    """The shipped source model of a scenario's domain (``target_rope`` -> ``source_rope``)."""
    import yaml

    from focus_drake.paths import default_pretrained, resolve_scenario_path

    try:
        path = resolve_scenario_path(scenario)
        data = yaml.safe_load(path.read_text())
    except (FileNotFoundError, yaml.YAMLError) as exc:
        raise RunError(f"cannot read scenario {scenario}: {exc}") from None
    domain = data.get("domain", "rope") if isinstance(data, dict) else "rope"
    try:
        return default_pretrained(domain)
    except KeyError as exc:
        raise RunError(f"{path}: field 'domain': {exc.args[0]}") from None


def run_thresholds(cfg: OnlineConfig) -> dict:
    """gamma and d_max of a run with where each came from (flag / checkpoint / domain default);
    written to config.json when the run starts."""
    from focus_drake.learning.thresholds import resolve_thresholds

    model = _load_dynamics(cfg.pretrained, None)
    return resolve_thresholds(model, model.domain, gamma=cfg.gamma, d_max=cfg.d_max,
                              checkpoint=str(cfg.pretrained))


def thresholds_line(run_dir) -> str:
    """``gamma ... (source), d_max ... (source)`` from a run's config.json."""
    from focus_drake.learning.thresholds import describe

    try:
        t = json.loads((Path(run_dir) / "config.json").read_text()).get("thresholds")
    except (OSError, json.JSONDecodeError):
        t = None
    return describe(t) if t else "gamma / d_max: not recorded (run started before calibration)"


def read_config(run_dir) -> OnlineConfig:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise RunError(f"no run here: {path} is missing")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RunError(f"corrupt run config {path}: {exc}") from None
    return OnlineConfig.from_dict(d["config"])


def completed_episodes(run_dir) -> int:
    """Number of consecutive finished episodes from episode 0."""
    k = 0
    while (Path(run_dir) / "episodes" / f"episode_{k:06d}.json").exists():
        k += 1
    return k


def read_episode_rows(run_dir) -> list[dict]:
    rows = []
    for k in range(completed_episodes(run_dir)):
        path = Path(run_dir) / "episodes" / f"episode_{k:06d}.json"
        try:
            rows.append(json.loads(path.read_text()))
        except json.JSONDecodeError as exc:
            raise RunError(f"corrupt episode record {path}: {exc}") from None
    return rows


def models_for_iteration(run_dir, cfg: OnlineConfig, iteration: int, domain) -> Models:
    """The models the episodes of ``iteration`` plan with: those fine-tuned after iteration
    i-1 (i-2 with asynchronous fine-tuning), the pre-trained model before any."""
    source = iteration - (2 if cfg.async_finetune else 1)
    if source < 0:
        return Models(_load_dynamics(cfg.pretrained, domain), None)
    dyn = _load_dynamics(dynamics_path(run_dir, source), domain)
    mde = _load_mde(mde_path(run_dir, source), domain) if cfg.uses_mde and mde_path(run_dir, source).exists() else None
    if cfg.uses_mde and mde is None and _episode_transitions(run_dir, (source + 1) * cfg.episodes_per_iteration) is not None:
        raise RunError(f"MDE checkpoint missing: {mde_path(run_dir, source)}")
    return Models(dyn, mde)


class OnlineRun:
    """An online-learning run in ``run_dir`` (see the module docstring).

    ``OnlineRun(run_dir, config)`` starts a new run (the folder must not hold one);
    ``OnlineRun(run_dir, resume=True)`` continues one from its config.json;
    ``OnlineRun(run_dir, config, resume=True)`` checks that ``config`` is the run's, except that
    a larger ``iterations`` extends the run (config.json is updated, ``extended_from`` records
    the old count). Episode N always uses the random stream [seed, N], so an extended run
    equals one started with the larger count.
    """

    def __init__(self, run_dir, config: OnlineConfig | None = None, resume: bool = False, env=None):
        self.run_dir = Path(run_dir)
        self._env = env
        if resume and not (self.run_dir / "config.json").exists():
            read_config(self.run_dir)  # RunError naming the missing config.json (no folder made)
        if not resume and config is not None:
            from focus_drake.input_checks import check_online_config

            if not config.pretrained:
                config = OnlineConfig(**{**asdict(config), "pretrained": default_pretrained_for(config.scenario)})
            config.validate()  # before the folder is created
            check_online_config(config)  # the scenario and the pre-trained checkpoint too
        with FolderLock(self.run_dir, "online"):  # one writer per run folder
            self._init_locked(config, resume)

    def _init_locked(self, config, resume):
        cfg_path = self.run_dir / "config.json"
        if resume:
            self.config = read_config(self.run_dir)
            asked, stored = asdict(config) if config is not None else None, asdict(self.config)
            if asked is not None and asked != stored:
                diff = {k: (v, asked[k]) for k, v in stored.items() if asked[k] != v}
                if set(diff) == {"iterations"} and config.iterations > self.config.iterations:
                    self._extend(cfg_path, config.iterations)
                else:
                    raise RunError(f"{cfg_path}: the run was started with other settings "
                                   f"(field: (run's, asked for)) {diff}; only a larger 'iterations' "
                                   "can extend a run")
        else:
            if cfg_path.exists():
                raise RunError(f"{self.run_dir} already holds a run: pass resume=True (--resume) or another folder")
            if config is None:
                raise ValueError("a new run needs a config")
            if not config.pretrained:
                config = OnlineConfig(**{**asdict(config), "pretrained": default_pretrained_for(config.scenario)})
            self.config = config.validate()
            thresholds = run_thresholds(self.config)
            self.run_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_json(cfg_path, {"config": asdict(self.config), "thresholds": thresholds,
                                         "versions": package_versions()})
        self.config.validate()
        if resume:
            check_run_folder(self.run_dir, self.config)
        for p in _paths(self.run_dir).values():
            if p.suffix != ".json":
                p.mkdir(parents=True, exist_ok=True)

    def _extend(self, cfg_path: Path, iterations: int) -> None:
        record = json.loads(cfg_path.read_text())
        record.setdefault("extended_from", []).append(self.config.iterations)
        record["config"]["iterations"] = iterations
        atomic_write_json(cfg_path, record)
        self.config = read_config(self.run_dir)

    @property
    def env(self):
        if self._env is None:
            from focus_drake.runs.registry import make_environment

            self._env = make_environment(self.config.scenario)
        return self._env

    def run(self, progress: bool = True, stop_after_episodes: int | None = None,
            workers: int = 1) -> dict:
        """Run (or continue) until every iteration is fine-tuned. ``stop_after_episodes``
        returns early after that many new episodes (for tests and demos). Holds the run
        folder's lock (a second writer is refused naming this process's PID). ``workers`` > 1
        runs each iteration's episodes in that many worker processes (see
        :class:`EpisodePool`; the data is the same for any number of workers). Workers build
        their own scene from ``config.scenario`` (an ``env`` given to the constructor is used by
        the parent only)."""
        with FolderLock(self.run_dir, "online"):
            return self._run_locked(progress, stop_after_episodes, workers)

    @property
    def fingerprint(self) -> dict:
        """Scenario fingerprint and seed stored in every episode file."""
        from focus_drake.integrity import scenario_fingerprint
        from focus_drake.runs.registry import load_any_scenario

        if getattr(self, "_fingerprint", None) is None:
            # From the scenario file as the run names it (as check_run_folder computes it).
            self._fingerprint = scenario_fingerprint(load_any_scenario(self.config.scenario),
                                                     self.config.seed)
        return self._fingerprint

    def _run_locked(self, progress: bool, stop_after_episodes: int | None, workers: int = 1) -> dict:
        cfg = self.config
        use_thread_policy(cfg.torch_threads)
        workers = _check_workers(workers)
        env = self.env
        tasks = env.tasks()
        if not tasks:
            raise RunError(f"scenario {cfg.scenario} lists no tasks (start/goal pairs)")
        problem = planning_problem(env, cfg.planner_max_steps)
        total = cfg.iterations * cfg.episodes_per_iteration
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=completed_episodes(self.run_dir), desc=f"online {cfg.method}",
                       unit="episode")
        background = None
        pool = None
        new_episodes = 0
        try:
            for iteration in range(cfg.iterations):
                first, last = iteration * cfg.episodes_per_iteration, (iteration + 1) * cfg.episodes_per_iteration
                if completed_episodes(self.run_dir) >= last and iteration_done(self.run_dir, iteration):
                    continue
                # Episodes need the models of iteration - 1 (or - 2 when asynchronous).
                needed = iteration - (2 if cfg.async_finetune else 1)
                if needed >= 0 and not iteration_done(self.run_dir, needed):
                    background = self._join(background)
                    if not iteration_done(self.run_dir, needed):
                        finetune_iteration(self.run_dir, needed)
                if workers > 1 and completed_episodes(self.run_dir) < last:
                    if pool is None:
                        pool = EpisodePool(workers, cfg.scenario)
                    budget = None if stop_after_episodes is None else stop_after_episodes - new_episodes
                    done = self._parallel_episodes(pool, iteration, last, bar, budget)
                    new_episodes += done
                    if budget is not None and done >= budget:
                        return self.summary()
                models = None
                while completed_episodes(self.run_dir) < last:
                    k = completed_episodes(self.run_dir)
                    if models is None:
                        models = models_for_iteration(self.run_dir, cfg, iteration, env.domain)
                    self._episode(env, models, tasks, problem, k, iteration)
                    new_episodes += 1
                    if bar is not None:
                        bar.update(1)
                    if stop_after_episodes is not None and new_episodes >= stop_after_episodes:
                        return self.summary()
                # Fine-tune after this iteration (in the background when asynchronous).
                background = self._join(background)
                if not iteration_done(self.run_dir, iteration):
                    if cfg.async_finetune and iteration < cfg.iterations - 1:
                        background = self._start_background(iteration)
                    else:
                        finetune_iteration(self.run_dir, iteration)
                self.write_tables()
            background = self._join(background)
            for iteration in range(cfg.iterations):
                if not iteration_done(self.run_dir, iteration):
                    finetune_iteration(self.run_dir, iteration)
        finally:
            if pool is not None:
                pool.close()
            if background is not None:
                background.join()
            if bar is not None:
                bar.close()
        self.write_tables()
        return self.summary()

    def _episode(self, env, models, tasks, problem, k, iteration):
        traj, metrics, plans = online_episode(env, models, tasks, problem, self.config, k)
        self._write_episode(k, iteration, traj, metrics, plans, env.domain)

    def _write_episode(self, k, iteration, traj, metrics, plans, domain):
        """Episode k's data, then its json (which marks it done); the parent is the only
        writer of the run folder."""
        cfg = self.config
        data_used = _count_transitions(self.run_dir, iteration, cfg)
        save_trajectory(self.run_dir / "data", k, traj["states"], traj["actions"], traj["contact"],
                        fingerprint=self.fingerprint,
                        **{key: traj[key] for key in ("planned_next", "model_next", "plan_error", "attempt")})
        from focus_drake.plan_records import save_episode_plans

        save_episode_plans(self.run_dir / "plans", k, plans, domain)
        metrics.update(episode=k, iteration=iteration, method=cfg.method, seed=cfg.seed, data_used=data_used)
        atomic_write_json(self.run_dir / "episodes" / f"episode_{k:06d}.json", metrics)

    def _parallel_episodes(self, pool, iteration, last, bar, budget=None) -> int:
        """The rest of ``iteration``'s episodes (up to ``budget`` of them) in ``pool``; results
        come back in episode order and are written here. Returns how many were written."""
        first = completed_episodes(self.run_dir)
        todo = list(range(first, last))
        if budget is not None:
            todo = todo[:max(budget, 0)]
        jobs = [("online", str(self.run_dir), iteration, k) for k in todo]
        written = 0
        for k, traj, metrics, plans, domain in pool.imap(jobs):
            from focus_drake.domains import get_domain

            self._write_episode(k, iteration, traj, metrics, plans, get_domain(domain))
            written += 1
            if bar is not None:
                bar.update(1)
        return written

    def _start_background(self, iteration):
        import multiprocessing as mp

        import os

        proc = mp.get_context("spawn").Process(target=_background_finetune,
                                               args=(str(self.run_dir), iteration, os.getpid()))
        proc.start()
        return proc

    @staticmethod
    def _join(proc):
        if proc is not None:
            proc.join()
            if proc.exitcode != 0:
                raise RunError(f"background fine-tuning failed (exit code {proc.exitcode})")
        return None

    def write_tables(self) -> None:
        from focus_drake.evaluation import write_csv

        rows = [{k: v for k, v in r.items() if k != "plan_records"} for r in read_episode_rows(self.run_dir)]
        if rows:
            write_csv(rows, self.run_dir / "metrics.csv")
        its = []
        for path in sorted((self.run_dir / "iterations").glob("iteration_*.json")):
            rec = json.loads(path.read_text())
            flat = {"iteration": rec["iteration"], "transitions": rec["transitions"], "seconds": rec["seconds"],
                    "fraction_below_gamma": rec.get("fraction_below_gamma", float("nan"))}
            for key, value in rec.get("dynamics", {}).items():
                flat[f"dynamics_{key}"] = value
            for key, value in rec.get("mde", {}).items():
                flat[f"mde_{key}"] = value
            its.append(flat)
        if its:
            write_csv(its, self.run_dir / "iterations.csv")
        atomic_write_bytes(self.run_dir / "report.txt", self.report().encode())

    def summary(self) -> dict:
        rows = read_episode_rows(self.run_dir)
        return {
            "episodes": len(rows),
            "success_rate": float(np.mean([r["success"] for r in rows])) if rows else float("nan"),
            "transitions": int(sum(r["transitions"] for r in rows)),
            "iterations_fine_tuned": sum(iteration_done(self.run_dir, i) for i in range(self.config.iterations)),
        }

    def report(self) -> str:
        cfg = self.config
        rows = read_episode_rows(self.run_dir)
        lines = [f"FOCUS online run: method {cfg.method}, seed {cfg.seed}, scenario {cfg.scenario}",
                 f"pre-trained model {cfg.pretrained}; {thresholds_line(self.run_dir)}",
                 f"{len(rows)} episodes, {sum(r['transitions'] for r in rows)} transitions", "",
                 "iteration  episodes  success  plans->goal  model_error  plan_s  sim_s"]
        for it in range(cfg.iterations):
            group = [r for r in rows if r["iteration"] == it]
            if not group:
                continue
            plans = sum(r["plans"] for r in group)
            lines.append(
                f"{it:9d}  {len(group):8d}  {np.mean([r['success'] for r in group]):7.2f}  "
                f"{(sum(r['plans_reaching_goal'] for r in group) / plans if plans else float('nan')):11.2f}  "
                f"{finite_mean([r['model_error'] for r in group]):11.4f}  "
                f"{sum(r['planning_seconds'] for r in group):6.1f}  {sum(r['sim_seconds'] for r in group):5.1f}")
        return "\n".join(lines) + "\n"


def _background_finetune(run_dir, iteration, parent_pid):
    """The asynchronous fine-tuning child: dies with the run's process (kill -9 included)."""
    from focus_drake.locks import exit_with_parent

    exit_with_parent(parent_pid)
    finetune_iteration(run_dir, iteration)


def check_run_folder(run_dir, cfg: OnlineConfig) -> None:
    """Before resuming: every episode file is of the run's scenario and seed, and every
    dynamics checkpoint in models/ has the pre-trained model's shapes (RunError naming the
    file and the field)."""
    from focus_drake.data import list_trajectories
    from focus_drake.integrity import (fingerprint_mismatch, read_fingerprint,
                                       scenario_fingerprint)
    from focus_drake.learning.checkpoint import read_checkpoint
    from focus_drake.runs.registry import load_any_scenario

    run_dir = Path(run_dir)
    expected = scenario_fingerprint(load_any_scenario(cfg.scenario), cfg.seed)
    for path in list_trajectories(run_dir / "data") if (run_dir / "data").is_dir() else []:
        fp = read_fingerprint(path)
        if fp is not None:
            err = fingerprint_mismatch(path, fp, expected, f"the run's config (scenario {cfg.scenario}, seed {cfg.seed})")
            if err is not None:
                raise RunError(str(err))
    try:
        reference = read_checkpoint(cfg.pretrained)
    except UserError as exc:
        raise RunError(f"the run's pre-trained model: {exc}") from None
    ref_shapes = reference.get("shapes", {})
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


def _count_transitions(run_dir, iteration, cfg) -> int:
    """Target transitions the episodes of ``iteration`` were trained on."""
    source = iteration - (2 if cfg.async_finetune else 1)
    if source < 0:
        return 0
    path = Path(run_dir) / "iterations" / f"iteration_{source:03d}.json"
    return int(json.loads(path.read_text())["transitions"]) if path.exists() else 0


# ------------------------------------------------------------------------------------------
# evaluation of the frozen models of every iteration
# ------------------------------------------------------------------------------------------
def evaluate_run(run_dir, episodes_per_iteration: int = 10, iterations=None, plan_time_limit_s: float = 15.0,
                 progress: bool = True, env=None, workers: int = 1) -> list[dict]:
    """Episodes on the scenario's fixed tasks with each iteration's frozen models, no random
    accepts, a longer plan timeout, replanning when the observed error exceeds
    ``replan_error``. Resumable: results go to evaluation/eval_III_EEE.json one per episode
    (with the trajectory eval_III_EEE.npz and the plans eval_III_EEE_plans.npz, for replays).
    Iteration -1 (stored as 0 in the table) is the pre-trained model; iteration i uses the
    models fine-tuned after online iteration i. ``workers`` > 1 runs the episodes in worker
    processes (same results; this process writes every file). Returns the episode rows."""
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    use_thread_policy(cfg.torch_threads)
    workers = _check_workers(workers)
    if env is None and workers == 1:
        from focus_drake.runs.registry import make_environment

        env = make_environment(cfg.scenario)
    out = run_dir / "evaluation"
    out.mkdir(exist_ok=True)
    done_its = [i for i in range(cfg.iterations) if iteration_done(run_dir, i)]
    its = done_its if iterations is None else [i for i in iterations if i in done_its]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(its) * episodes_per_iteration, desc=f"evaluate {cfg.method}", unit="episode")
    results = {}
    for it in its:
        for e in range(episodes_per_iteration):
            path = out / f"eval_{it:03d}_{e:03d}.json"
            if path.exists():
                results[it, e] = json.loads(path.read_text())
                if bar is not None:
                    bar.update(1)
    todo = [(it, e) for it in its for e in range(episodes_per_iteration) if (it, e) not in results]
    records = {it: json.loads((run_dir / "iterations" / f"iteration_{it:03d}.json").read_text()) for it in its}

    def finished(it, e, traj, metrics, plans, domain):
        from focus_drake.plan_records import save_plans

        path = out / f"eval_{it:03d}_{e:03d}.json"
        # The trajectory and the plans (for replays: focus-drake view --run), then the json.
        atomic_save_npz(path.with_suffix(".npz"), **traj)
        save_plans(path.with_name(path.stem + "_plans.npz"), plans, domain)
        metrics.update(iteration=it, eval_episode=e, method=cfg.method, seed=cfg.seed,
                       data_used=records[it]["transitions"])
        atomic_write_json(path, metrics)
        results[it, e] = metrics
        if bar is not None:
            bar.update(1)

    try:
        if todo and workers > 1:
            pool = EpisodePool(workers, cfg.scenario)
            try:
                jobs = [("eval", str(run_dir), it, e, plan_time_limit_s) for it, e in todo]
                from focus_drake.domains import get_domain

                for (it, e), (_, traj, metrics, plans, domain) in zip(todo, pool.imap(jobs)):
                    finished(it, e, traj, metrics, plans, get_domain(domain))
            finally:
                pool.close()
        elif todo:
            tasks = env.tasks()
            problem = planning_problem(env, cfg.planner_max_steps)
            models, models_it = None, None
            for it, e in todo:
                if models_it != it:
                    models, models_it = frozen_models(run_dir, cfg, it, env.domain), it
                traj, metrics, plans = eval_episode(env, models, tasks, problem, cfg, it, e,
                                                    plan_time_limit_s)
                finished(it, e, traj, metrics, plans, env.domain)
    finally:
        if bar is not None:
            bar.close()
    rows = [results[it, e] for it in its for e in range(episodes_per_iteration)]
    from focus_drake.evaluation import write_csv

    if rows:
        write_csv([{k: v for k, v in r.items() if k != "plan_records"} for r in rows], run_dir / "evaluation.csv")
    return rows


def frozen_models(run_dir, cfg: OnlineConfig, iteration: int, domain) -> Models:
    """The models fine-tuned after ``iteration`` (what evaluation plans with)."""
    run_dir = Path(run_dir)
    dyn = _load_dynamics(dynamics_path(run_dir, iteration), domain)
    mde = (_load_mde(mde_path(run_dir, iteration), domain)
           if cfg.uses_mde and mde_path(run_dir, iteration).exists() else None)
    return Models(dyn, mde)


# ------------------------------------------------------------------------------------------
# parallel episodes: worker processes (the models are frozen within an iteration and episode k
# has its own random stream, so an episode's result does not depend on which process runs it)
# ------------------------------------------------------------------------------------------
def _check_workers(workers) -> int:
    try:
        n = int(workers)
    except (TypeError, ValueError):
        raise InputError(f"workers must be a whole number >= 1, got {workers!r}") from None
    if n < 1:
        raise InputError(f"workers must be >= 1, got {workers}")
    return n


class EpisodePool:
    """``workers`` spawned processes, each with one torch thread and its own scene built from
    ``scenario``, that run online or evaluation episodes and send their results back; they exit
    when this process dies (even by SIGKILL). Only the parent writes to the run folder."""

    def __init__(self, workers: int, scenario: str):
        import multiprocessing as mp

        self._pool = mp.get_context("spawn").Pool(
            workers, initializer=_episode_worker_init, initargs=(os.getpid(), str(scenario)))

    def imap(self, jobs):
        """Results of ``jobs`` in order: (key, trajectory, metrics, plans, domain name) each."""
        return self._pool.imap(_episode_worker_job, jobs, chunksize=1)

    def close(self) -> None:
        self._pool.terminate()
        self._pool.join()


_WORKER: dict = {}


def _episode_worker_init(parent_pid: int, scenario: str) -> None:
    from focus_drake.locks import exit_with_parent

    use_thread_policy(1)
    exit_with_parent(parent_pid)  # a worker dies with its run (kill -9 included)
    from focus_drake.runs.registry import make_environment

    _WORKER["env"] = make_environment(scenario)
    _WORKER["models"] = (None, None)
    _WORKER["configs"] = {}


def _episode_worker_job(job):
    """("online", run_dir, iteration, k) or ("eval", run_dir, iteration, e, plan_time_limit_s)
    -> (k or e, trajectory, metrics, plans, domain name)."""
    kind, run_dir, iteration, k = job[:4]
    env = _WORKER["env"]
    if run_dir not in _WORKER["configs"]:
        cfg = read_config(run_dir)
        _WORKER["configs"][run_dir] = (cfg, env.tasks(), planning_problem(env, cfg.planner_max_steps))
    cfg, tasks, problem = _WORKER["configs"][run_dir]
    key = (kind, run_dir, iteration)
    if _WORKER["models"][0] != key:
        _WORKER["models"] = (None, None)  # free the previous iteration's models first
        if kind == "online":
            models = models_for_iteration(run_dir, cfg, iteration, env.domain)
        else:
            models = frozen_models(run_dir, cfg, iteration, env.domain)
        _WORKER["models"] = (key, models)
    models = _WORKER["models"][1]
    if kind == "online":
        traj, metrics, plans = online_episode(env, models, tasks, problem, cfg, k)
    else:
        traj, metrics, plans = eval_episode(env, models, tasks, problem, cfg, iteration, k, job[4])
    return k, traj, metrics, plans, env.domain.name
