"""Batched kinodynamic RRT over a learned dynamics model, constrained by an MDE.

Each extension
  1. picks a target: with probability ``goal_bias`` the goal itself (then "nearest" and "best"
     mean smallest ``domain.goal_distance``), otherwise a random point in projection space
     (then they mean smallest Euclidean distance between projections);
  2. finds the nearest tree node (vectorised numpy over the whole tree);
  3. samples K candidate actions from it and propagates all of them in ONE batched dynamics
     call and ONE batched MDE call per step;
  4. keeps the valid candidate that ends closest to the target. A candidate is valid if every
     step is feasible and its predicted error is below d_max - or, for an extension drawn as a
     random accept (probability ``random_accept_prob`` per extension, off with
     ``random_accepts=False``), whatever its predicted error.

Random accepts are drawn once per extension, not per candidate: with K = 64 candidates a
per-candidate draw would let an unchecked edge into almost every other extension, while the
original (one candidate per extension) accepted one in a hundred.

Stops at the goal (``domain.goal_reached``), after ``max_extensions``, after ``time_limit_s``
or after ``max_rejections_in_a_row`` extensions in a row added nothing ("not progressing").
Returns the path to the goal, or else the path to the node closest to the goal, shortcut-
smoothed. With the same ``rng`` seed the result is identical (unless the time limit cut it).

``dynamics.predict(states (B, S), actions (B, A)) -> (B, S)``;
``mde.predict_error(states, actions, next_states) -> (B,)`` or ``mde=None`` (AllDataNoMDE:
no error constraint; errors are reported as NaN).
"""


import json
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from focus_drake.domains.base import Domain
from focus_drake.learning.thresholds import model_d_max
from focus_drake.planning.sampling import default_projection
from focus_drake.planning.smoothing import shortcut_smooth


@dataclass
class PlannerConfig:
    """Planner hyperparameters (defaults: the original implementation's, where it had one).

    Attributes:
        num_candidates: K, candidate actions propagated per extension in one batch.
        max_extensions: extension budget (original: 1600).
        time_limit_s: wall-clock budget for tree growth (s).
        max_rejections_in_a_row: "not progressing" limit (original: 128).
        goal_bias: probability of extending toward the goal (OMPL's default 0.05).
        d_max: threshold on the predicted model error; None = the dynamics model's calibrated d_max
            (its checkpoint's, focus_drake.learning.thresholds), else the domain's (rope 0.08, water 0.07).
        random_accepts: allow random accepts (switch off for evaluation).
        random_accept_prob: probability that an extension ignores the MDE (original: 0.01).
        target_margin: without a ``sample_target``, targets are uniform in the tree's bounding
            box in projection space grown by this much on every side (projection units, m).
        smoothing_tries: shortcut tries (original: 25); 0 disables smoothing.
        shortcut_max_step: longest straight shortcut step, measured by ``action_norm`` (m).
    """

    num_candidates: int = 64
    max_extensions: int = 1600
    time_limit_s: float = 30.0
    max_rejections_in_a_row: int = 128
    goal_bias: float = 0.05
    d_max: float | None = None
    random_accepts: bool = True
    random_accept_prob: float = 0.01
    target_margin: float = 0.25
    smoothing_tries: int = 25
    shortcut_max_step: float = 0.10

    def validate(self) -> None:
        checks = {
            "num_candidates": self.num_candidates >= 1,
            "max_extensions": self.max_extensions >= 0,
            "time_limit_s": self.time_limit_s > 0,
            "max_rejections_in_a_row": self.max_rejections_in_a_row >= 1,
            "goal_bias": 0.0 <= self.goal_bias <= 1.0,
            "random_accept_prob": 0.0 <= self.random_accept_prob <= 1.0,
            "target_margin": self.target_margin >= 0,
            "smoothing_tries": self.smoothing_tries >= 0,
            "shortcut_max_step": self.shortcut_max_step > 0,
        }
        if self.d_max is not None:
            checks["d_max"] = self.d_max > 0
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(
                "PlannerConfig: invalid " + ", ".join(f"{n}={getattr(self, n)!r}" for n in bad)
            )


@dataclass
class PlanStats:
    extensions: int = 0  # extension attempts
    accepted_extensions: int = 0  # extensions that added an edge
    propagations: int = 0  # model transitions predicted while growing the tree
    dynamics_calls: int = 0  # batched dynamics calls while growing the tree
    mde_edges: int = 0  # transitions scored by the MDE while growing the tree
    mde_rejections: int = 0  # feasible candidates rejected by the MDE alone
    random_accepts: int = 0  # tree edges accepted although the MDE predicted >= d_max
    planning_seconds: float = 0.0  # tree growth
    smoothing_seconds: float = 0.0
    smoothing_propagations: int = 0
    shortcuts: int = 0
    unsmoothed_length: int = 0
    tree_size: int = 0  # nodes, root included
    stop_reason: str = ""  # goal_reached | max_extensions | time_limit | not_progressing


@dataclass
class Plan:
    """A planned action sequence and what the model predicts for it.

    Attributes:
        actions: (T, A) actions, executed in order.
        states: (T+1, S) predicted states, ``states[0]`` the start.
        errors: (T,) MDE-predicted error of each action (NaN without an MDE).
        random_accepted: (T,) True where an edge was kept although its error was >= d_max.
        reached_goal: whether ``states[-1]`` is in the goal region.
        goal_distance: ``domain.goal_distance(states[-1], goal)``.
        goal: the goal the plan was made for.
        stats: counters and timings.
        tree_states, tree_parents, tree_errors: the RRT (N, S), (N,) int with -1 at the root,
            and (N,) the predicted error of the edge into each node - for drawing.
        serial: set by :class:`focus_drake.systems.planner.RRTPlannerSystem` so that consumers
            can tell successive plans apart (0 for a direct ``plan`` call).
    """

    actions: np.ndarray
    states: np.ndarray
    errors: np.ndarray
    random_accepted: np.ndarray
    reached_goal: bool
    goal_distance: float
    goal: np.ndarray | None
    stats: PlanStats = field(default_factory=PlanStats)
    tree_states: np.ndarray | None = None
    tree_parents: np.ndarray | None = None
    tree_errors: np.ndarray | None = None
    serial: int = 0

    @property
    def num_actions(self) -> int:
        return len(self.actions)

    _ARRAYS = ("actions", "states", "errors", "random_accepted", "tree_states", "tree_parents",
               "tree_errors")

    def save(self, path) -> None:
        """Write the plan to an ``.npz`` readable with numpy alone (atomically)."""
        from dataclasses import asdict

        from focus_drake.data import atomic_save_npz

        arrays = {k: getattr(self, k) for k in self._ARRAYS if getattr(self, k) is not None}
        if self.goal is not None:
            arrays["goal"] = self.goal
        meta = {"reached_goal": self.reached_goal, "goal_distance": self.goal_distance,
                "serial": self.serial, "stats": asdict(self.stats)}
        atomic_save_npz(path, meta_json=np.array(json.dumps(meta)), **arrays)

    @staticmethod
    def load(path) -> "Plan":
        """Read a plan written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as data:
            if "meta_json" not in data or "actions" not in data:
                raise ValueError(f"{path} is not a saved Plan (no 'meta_json' or 'actions')")
            meta = json.loads(str(data["meta_json"]))
            arrays = {k: (data[k] if k in data else None) for k in Plan._ARRAYS}
            goal = data["goal"] if "goal" in data else None
        return Plan(goal=goal, reached_goal=bool(meta["reached_goal"]),
                    goal_distance=float(meta["goal_distance"]), serial=int(meta["serial"]),
                    stats=PlanStats(**meta["stats"]), **arrays)

    @staticmethod
    def empty(start_state, goal, action_dim: int) -> "Plan":
        """A plan with no actions (what a planner outputs before it first plans)."""
        start = np.asarray(start_state, dtype=float).reshape(1, -1)
        return Plan(
            actions=np.zeros((0, action_dim)),
            states=start,
            errors=np.zeros(0),
            random_accepted=np.zeros(0, dtype=bool),
            reached_goal=False,
            goal_distance=float("inf"),
            goal=None if goal is None else np.asarray(goal, dtype=float),
        )


class _Tree:
    """Preallocated node arrays; the nearest-neighbour queries run over ``[:size]``."""

    def __init__(self, capacity, state_dim, action_dim, proj_dim):
        self.states = np.empty((capacity, state_dim))
        self.actions = np.full((capacity, action_dim), np.nan)
        self.proj = np.empty((capacity, proj_dim))
        self.parent = np.full(capacity, -1, dtype=np.int64)
        self.error = np.full(capacity, np.nan)
        self.random_accepted = np.zeros(capacity, dtype=bool)
        self.goal_dist = np.empty(capacity)
        self.proj_sqnorm = np.empty(capacity)
        self.lower = np.full(proj_dim, np.inf)  # bounding box of the projections
        self.upper = np.full(proj_dim, -np.inf)
        self.size = 0

    def add(self, state, proj, goal_dist, parent, action, error, random_accepted) -> int:
        n = self.size
        self.states[n] = state
        self.proj[n] = proj
        self.proj_sqnorm[n] = proj @ proj
        np.minimum(self.lower, proj, out=self.lower)
        np.maximum(self.upper, proj, out=self.upper)
        self.goal_dist[n] = goal_dist
        self.parent[n] = parent
        if action is not None:
            self.actions[n] = action
        self.error[n] = error
        self.random_accepted[n] = random_accepted
        self.size += 1
        return n

    def path_to(self, node):
        path = []
        while node >= 0:
            path.append(node)
            node = self.parent[node]
        return np.asarray(path[::-1], dtype=np.int64)


def plan(
    start_state,
    goal,
    dynamics,
    mde,
    feasible,
    sample_actions,
    domain: Domain,
    config: PlannerConfig | None = None,
    rng: np.random.Generator | int | None = None,
    *,
    projection: Callable[[np.ndarray], np.ndarray] | None = None,
    sample_target: Callable[[np.random.Generator], np.ndarray] | None = None,
    action_norm: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Plan:
    """Plan from ``start_state`` (S,) to ``goal`` (see module docstring).

    Args:
        feasible: ``feasible(states, actions, next_states) -> bool (B,)`` or None (all feasible).
        sample_actions: ``(state (S,), K, rng) -> (actions (K, A), num_steps (K,))``, see
            :mod:`focus_drake.planning.sampling`.
        rng: a numpy Generator or a seed.
        projection: ``(B, S) -> (B, P)`` for nearest-neighbour search; default
            :func:`~focus_drake.planning.sampling.default_projection` (rope: centroid + grippers).
        sample_target: ``rng -> (P,)`` random targets; default: uniform in the tree's bounding
            box grown by ``config.target_margin``.
        action_norm: size of a shortcut step, ``(B, A) -> (B,)``; default the L2 norm.
    """
    config = config or PlannerConfig()
    config.validate()
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    start = np.asarray(start_state, dtype=float).reshape(-1)
    if start.shape != (domain.state_dim,):
        raise ValueError(
            f"plan: start_state has {start.size} entries, domain '{domain.name}' needs "
            f"{domain.state_dim}"
        )
    if not np.all(np.isfinite(start)):
        raise ValueError("plan: start_state contains NaN or inf")
    # Some domains take goal=None to mean their task's default goal (water).
    goal = None if goal is None else np.asarray(goal, dtype=float)
    projection = projection or default_projection(domain)
    # None: the dynamics checkpoint's calibrated d_max, the domain's for a model without one
    d_max = model_d_max(dynamics, domain) if config.d_max is None else config.d_max
    ref = list(domain.action_reference_indices)
    num_k = config.num_candidates
    stats = PlanStats()

    t0 = time.perf_counter()
    start_proj = np.asarray(projection(start[None]), dtype=float)[0]
    # Multi-step candidates add one node per step; size the tree for the worst case lazily.
    tree = _Tree(1 + config.max_extensions, domain.state_dim, domain.action_dim, start_proj.size)
    tree.add(start, start_proj, float(domain.goal_distance(start[None], goal)[0]), -1, None,
             np.nan, False)
    goal_node = 0 if bool(domain.goal_reached(start[None], goal)[0]) else -1
    rejections_in_a_row = 0
    stats.stop_reason = "goal_reached" if goal_node >= 0 else "max_extensions"

    while goal_node < 0 and stats.extensions < config.max_extensions:
        if time.perf_counter() - t0 > config.time_limit_s:
            stats.stop_reason = "time_limit"
            break
        stats.extensions += 1
        # Draw every random number unconditionally so that flags do not shift the stream.
        toward_goal = rng.random() < config.goal_bias
        random_accept = (rng.random() < config.random_accept_prob) and config.random_accepts
        n = tree.size
        if toward_goal:
            target = None
            nearest = int(np.argmin(tree.goal_dist[:n]))
        else:
            if sample_target is not None:
                target = np.asarray(sample_target(rng), dtype=float)
            else:
                target = rng.uniform(tree.lower - config.target_margin,
                                     tree.upper + config.target_margin)
            # |p - t|^2 up to the constant |t|^2, as one matrix-vector product over the tree.
            nearest = int(np.argmin(tree.proj_sqnorm[:n] - 2.0 * (tree.proj[:n] @ target)))

        first_actions, num_steps = sample_actions(tree.states[nearest], num_k, rng)
        first_actions = np.asarray(first_actions, dtype=float).reshape(num_k, domain.action_dim)
        num_steps = np.asarray(num_steps, dtype=np.int64).reshape(num_k)
        if num_steps.min() < 1:
            raise ValueError(f"plan: sample_actions returned num_steps {num_steps.min()} (< 1)")
        max_steps = int(num_steps.max())
        displacement = first_actions - tree.states[nearest][ref][None, :]

        current = np.repeat(tree.states[nearest][None, :], num_k, axis=0)
        valid = np.ones(num_k, dtype=bool)
        step_states = np.empty((max_steps, num_k, domain.state_dim))
        step_actions = np.empty((max_steps, num_k, domain.action_dim))
        step_errors = np.full((max_steps, num_k), np.nan)
        step_under = np.ones((max_steps, num_k), dtype=bool)
        for step in range(max_steps):
            # Candidates that are done or already invalid are not propagated further.
            idx = np.flatnonzero(valid & (num_steps > step))
            if idx.size == 0:
                break
            x = current[idx]
            u = first_actions[idx] if step == 0 else x[:, ref] + displacement[idx]
            x_next = np.asarray(dynamics.predict(x, u), dtype=float).reshape(idx.size, -1)
            stats.dynamics_calls += 1
            stats.propagations += idx.size
            # A model that diverges (NaN/inf) makes the candidate invalid, never the tree.
            ok = np.isfinite(x_next).all(axis=1)
            if feasible is not None:
                ok &= np.asarray(feasible(x, u, x_next), dtype=bool).reshape(idx.size)
            if mde is not None and ok.any():
                # The MDE is the expensive check: score only the feasible candidates.
                sel = np.flatnonzero(ok)
                err = np.asarray(mde.predict_error(x[sel], u[sel], x_next[sel]),
                                 dtype=float).reshape(sel.size)
                stats.mde_edges += sel.size
                under = err < d_max
                stats.mde_rejections += int((~under).sum())
                step_errors[step, idx[sel]] = err
                step_under[step, idx[sel]] = under
                ok[sel] = under | random_accept
            valid[idx] = ok
            current[idx] = x_next
            step_states[step, idx] = x_next
            step_actions[step, idx] = u

        candidates = np.flatnonzero(valid)
        if candidates.size == 0:
            rejections_in_a_row += 1
            if rejections_in_a_row >= config.max_rejections_in_a_row:
                stats.stop_reason = "not_progressing"
                break
            continue
        rejections_in_a_row = 0
        stats.accepted_extensions += 1
        ends = current[candidates]
        if toward_goal:
            score = np.asarray(domain.goal_distance(ends, goal), dtype=float)
        else:
            score = ((np.asarray(projection(ends), dtype=float) - target) ** 2).sum(axis=1)
        best = int(candidates[int(np.argmin(score))])

        steps = int(num_steps[best])
        if tree.size + steps > len(tree.parent):
            _grow(tree, tree.size + steps + config.max_extensions)
        new_states = step_states[:steps, best]
        new_proj = np.asarray(projection(new_states), dtype=float)
        new_goal = np.asarray(domain.goal_distance(new_states, goal), dtype=float)
        reached = np.asarray(domain.goal_reached(new_states, goal), dtype=bool).reshape(steps)
        parent = nearest
        for s in range(steps):
            accepted_anyway = not bool(step_under[s, best])
            stats.random_accepts += int(accepted_anyway)
            parent = tree.add(new_states[s], new_proj[s], new_goal[s], parent,
                              step_actions[s, best], step_errors[s, best], accepted_anyway)
            if goal_node < 0 and reached[s]:
                goal_node = parent
        if goal_node >= 0:
            stats.stop_reason = "goal_reached"

    stats.planning_seconds = time.perf_counter() - t0
    stats.tree_size = tree.size
    end_node = goal_node if goal_node >= 0 else int(np.argmin(tree.goal_dist[:tree.size]))
    path = tree.path_to(end_node)
    states = tree.states[path].copy()
    actions = tree.actions[path[1:]].copy()
    errors = tree.error[path[1:]].copy()
    random_accepted = tree.random_accepted[path[1:]].copy()
    stats.unsmoothed_length = len(actions)

    if config.smoothing_tries > 0 and len(actions) >= 2:
        t1 = time.perf_counter()
        smoothed = shortcut_smooth(
            states, actions, errors, random_accepted, goal, dynamics, mde, feasible, domain,
            d_max=d_max, tries=config.smoothing_tries, max_step=config.shortcut_max_step,
            rng=rng, action_norm=action_norm,
        )
        states, actions = smoothed.states, smoothed.actions
        errors, random_accepted = smoothed.errors, smoothed.random_accepted
        stats.shortcuts = smoothed.shortcuts
        stats.smoothing_propagations = smoothed.propagations
        stats.smoothing_seconds = time.perf_counter() - t1

    final = states[-1:]
    return Plan(
        actions=actions,
        states=states,
        errors=errors,
        random_accepted=random_accepted,
        reached_goal=bool(domain.goal_reached(final, goal)[0]),
        goal_distance=float(domain.goal_distance(final, goal)[0]),
        goal=goal,
        stats=stats,
        tree_states=tree.states[:tree.size].copy(),
        tree_parents=tree.parent[:tree.size].copy(),
        tree_errors=tree.error[:tree.size].copy(),
    )


def _grow(tree: _Tree, capacity: int) -> None:
    for name in ("states", "actions", "proj", "parent", "error", "random_accepted", "goal_dist",
                 "proj_sqnorm"):
        old = getattr(tree, name)
        fill = {"parent": -1, "random_accepted": False, "actions": np.nan, "error": np.nan}
        new = np.full((capacity,) + old.shape[1:], fill.get(name, 0), dtype=old.dtype)
        new[: tree.size] = old[: tree.size]
        setattr(tree, name, new)
