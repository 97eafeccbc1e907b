"""Batched kinodynamic RRT over a learned dynamics model, constrained by an MDE.

The tree grows in ROUNDS of E extensions (``extensions_per_round``). Each extension of a round
  1. picks a target: with probability ``goal_bias`` the goal itself (then "nearest" and "best"
     mean smallest ``domain.goal_distance``), otherwise a random point in projection space
     (then they mean smallest Euclidean distance between projections);
  2. finds the nearest tree node (all E queries in one (E, N) matrix product over the tree);
  3. samples K candidate actions from it (``random_target_candidates``, default all, limits
     an extension toward a random target to the first few: 1 is the original's one random
     control per extension). All E x K candidates of the round are propagated in
     ONE batched dynamics call per step;
  4. keeps the valid candidate that ends closest to the target. A candidate is valid if its
     prediction is finite, every step is feasible and its predicted error is below d_max - or,
     for an extension drawn as a random accept (probability ``random_accept_prob`` per
     extension, off with ``random_accepts=False``), whatever its predicted error.

Lazy checks (``lazy_checks``, default on). Feasibility and the MDE are the expensive checks
(inverse kinematics, voxel crops), and only the closest valid candidate of an extension is
ever used, so they are evaluated in the order of the candidates' distance to the target: first
every extension's c closest candidates, then the next 4c of the extensions still without a
valid one, then the next 16c, ..., until each extension has its closest valid candidate or has
run out (c, a power of two, is the plan's running number of candidates checked per accepted
extension, so that a plan where most candidates fail does not pay for many small check
rounds). A check round is one call per check over all pending extensions, each on the
survivors of the one before: the feasibility callable's first stage (rope: workspace, stretch,
obstacles), then the MDE. The feasibility's later, expensive stages (rope: inverse kinematics;
see ``feasibility_stages``) then run once over every candidate that passed those, and an
extension none of whose scanned candidates passes them goes on with its next chunk. The chosen candidate is exactly the one eager checking of all
candidates would choose (``lazy_checks=False`` checks all K at once, as a reference); only the
counters ``checked_candidates`` / ``feasibility_checks`` / ``mde_edges`` differ.

Random accepts are drawn once per extension, not per candidate: with K = 64 candidates a
per-candidate draw would let an unchecked edge into almost every other extension, while the
original (one candidate per extension) accepted one in a hundred. A randomly accepted edge
is still scored (its error is recorded and flagged).

How a round departs from the sequential RRT (E = 1 IS the sequential RRT: one extension per
round, each seeing every node added before it):
  * the E extensions of a round all see the tree as it was at the start of the round: a node
    added in a round cannot be the nearest node, nor widen the default target box, for another
    extension of the same round;
  * several goal-biased extensions of one round extend the same node (the one nearest the
    goal), each with its own K candidates; two extensions may add similar edges;
  * the goal test runs after the round's edges are inserted (in extension order); the first
    node in the goal ends growth, so a round may add a few nodes after the one that reached
    the goal;
  * the random stream is drawn per round (E goal-bias draws, E random-accept draws, the
    targets, then all E x K candidate actions), so plans for E != 1 differ from E = 1 ones,
    but the same seed and E give bit-identical plans when the extension budget, not the
    clock, ends growth;
  * rounds are cut short so that ``max_extensions`` and the "not progressing" limit stop
    growth after exactly as many extensions as sequentially.
Multi-step candidates (``num_steps`` > 1) are propagated through all their steps before any
check (the sequential planner stopped propagating a candidate at its first failed check), so
``propagations`` counts a few more transitions there; the chosen candidate is the same rule.

Stops at the goal (``domain.goal_reached``), after ``max_extensions``, after ``time_limit_s``
(checked between rounds; a safety cap, not a budget: docs/online.md) or when "not
progressing". ``not_progressing = "first_extensions"`` (the default, the original's
``TimeoutOrNotProgressing``: link_bot_planning/src/link_bot_planning/timeout_or_not_progressing.py
line 34 at cdee39f6, whose ``all_rejected`` flag is cleared by the first accepted extension,
ompl_rrt_wrapper.py line 156, and never set again) stops only when the FIRST
``not_progressing_extensions`` extensions all added nothing; once one extension added an edge
the tree grows to ``max_extensions``. ``"in_a_row"`` (this project's rule before issue 25)
stops after ``not_progressing_extensions`` extensions in a row added nothing.

Returns the path to the goal, or else the path to the node closest to the goal,
shortcut-smoothed (:mod:`focus_drake.planning.smoothing`). ``closest_node = "tree"`` (the
default, the original's approximate solution: OMPL's control RRT updates it only for motions
it adds, so the start never counts) picks the closest node other than the root whenever the
tree has one; ``"with_root"`` (the rule before issue 25) counts the root too, so a tree none
of whose nodes is closer to the goal than the start gives an empty plan. With the same
``rng`` seed the result is identical (unless the time limit cut it).

``dynamics.predict(states (B, S), actions (B, A)) -> (B, S)``;
``mde.predict_error(states, actions, next_states) -> (B,)`` or ``mde=None`` (AllDataNoMDE:
no error constraint; errors are reported as NaN).
"""


import json
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from focus_drake.checks.fields import load_json
from focus_drake.domains.base import Domain
from focus_drake.planning.mde_inputs import chained_errors, node_previous_errors
from focus_drake.planning.sampling import default_projection
from focus_drake.planning.smoothing import shortcut_smooth


NOT_PROGRESSING_RULES = ("first_extensions", "in_a_row")
CLOSEST_NODE_RULES = ("tree", "with_root")


@dataclass
class PlannerConfig:
    """Planner hyperparameters (defaults: the original implementation's, where it had one).

    Attributes:
        num_candidates: K, candidate actions propagated per extension (but see
            ``random_target_candidates``).
        random_target_candidates: candidates of an extension toward a random target (the first
            min(this, K) of its K draws); None: all K (the default, kept by measurement:
            docs/online.md). 1 is the original's structure, which applied ONE random control
            per extension (floating_rope_ompl.py line 432 at cdee39f6) and steered only
            goal-sampled extensions, with a gradient local planner (lines 411-430), for which
            the best of K is the stand-in here.
        extensions_per_round: E, extensions grown together: E x K candidates in one dynamics
            call per step (1: the sequential RRT; see the module docstring for how E > 1
            departs from it; the default was chosen by measurement, docs/planning.md).
        lazy_checks: check feasibility and the MDE in the order of the candidates' distance to
            the target until one passes (same choice as checking all, far fewer checks).
        max_extensions: extension budget (original: 1600, mde_online_learning.hjson line 10).
        time_limit_s: wall-clock cap on tree growth (s); a safety cap well above a normal
            plan's time (the original's was 99,999 s, mde_online_learning.hjson line 9), so
            that the extension budget, not the machine's load, ends growth (docs/online.md).
        not_progressing: "first_extensions" (the original): stop when the first
            ``not_progressing_extensions`` extensions all added nothing; "in_a_row": stop
            after that many extensions in a row added nothing (the rule before issue 25).
        not_progressing_extensions: the "not progressing" count (original: 128,
            ``attempted_extensions_threshold``, mde_online_learning.hjson line 13).
        closest_node: the node a plan that does not reach the goal ends at: "tree" (the
            original's): the closest to the goal among the nodes the planner added (the root
            only if it added none); "with_root": the closest including the root.
        goal_bias: probability of extending toward the goal (OMPL's default 0.05).
        d_max: threshold on the predicted model error, required with an MDE: a float resolved
            where the run or command starts (focus_drake.learning.thresholds.resolve_thresholds:
            a flag's, else the dynamics checkpoint's calibrated value, else the domain's). None
            only for planning without an MDE, where no error is predicted.
        random_accepts: allow random accepts (switch off for evaluation).
        random_accept_prob: probability that an extension ignores the MDE (original: 0.01).
        target_margin: without a ``sample_target``, targets are uniform in the tree's bounding
            box in projection space grown by this much on every side (projection units, m).
        smoothing_tries: shortcut tries (original: 25); 0 disables smoothing.
        smoothing_parallel: shortcut tries rolled out together in one batch (1: one after the
            other, as the original).
        shortcut_max_step: longest straight shortcut step, measured by ``action_norm`` (m).
    """

    num_candidates: int = 64
    random_target_candidates: int | None = None
    extensions_per_round: int = 16
    lazy_checks: bool = True
    max_extensions: int = 1600
    time_limit_s: float = 300.0
    not_progressing: str = "first_extensions"
    not_progressing_extensions: int = 128
    closest_node: str = "tree"
    goal_bias: float = 0.05
    d_max: float | None = None
    random_accepts: bool = True
    random_accept_prob: float = 0.01
    target_margin: float = 0.25
    smoothing_tries: int = 25
    smoothing_parallel: int = 8
    shortcut_max_step: float = 0.10

    def validate(self) -> None:
        checks = {
            "num_candidates": self.num_candidates >= 1,
            "random_target_candidates": (self.random_target_candidates is None
                                         or self.random_target_candidates >= 1),
            "extensions_per_round": self.extensions_per_round >= 1,
            "smoothing_parallel": self.smoothing_parallel >= 1,
            "max_extensions": self.max_extensions >= 0,
            "time_limit_s": self.time_limit_s > 0,
            "not_progressing": self.not_progressing in NOT_PROGRESSING_RULES,
            "not_progressing_extensions": self.not_progressing_extensions >= 1,
            "closest_node": self.closest_node in CLOSEST_NODE_RULES,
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

    def check_d_max(self, mde) -> None:
        """A planner with an MDE needs d_max (a float: thresholds are resolved where the run or
        command starts, not re-derived from the dynamics model here)."""
        if mde is not None and self.d_max is None:
            raise ValueError("PlannerConfig.d_max: planning with an MDE needs a float d_max, resolved "
                             "where the run or command starts "
                             "(focus_drake.learning.thresholds.resolve_thresholds)")


@dataclass
class PlanStats:
    extensions: int = 0  # extension attempts
    accepted_extensions: int = 0  # extensions that added an edge
    propagations: int = 0  # model transitions predicted while growing the tree
    dynamics_calls: int = 0  # batched dynamics calls while growing the tree
    checked_candidates: int = 0  # candidates that went through the (lazy) checks
    feasibility_checks: int = 0  # transitions checked for feasibility while growing the tree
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
    rounds: int = 0  # rounds of extensions (batched calls of E x K candidates)
    extensions_per_round: int = 1  # E of the config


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
            meta = load_json(str(data["meta_json"]))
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

    def add_many(self, states, proj, goal_dist, parents, actions, errors, random_accepted):
        """Append m nodes at once ((m, .) arrays); returns their indices."""
        m = len(states)
        n = self.size
        if n + m > len(self.parent):
            _grow(self, max(2 * len(self.parent), n + m))
        sl = slice(n, n + m)
        self.states[sl] = states
        self.proj[sl] = proj
        self.proj_sqnorm[sl] = np.einsum("ij,ij->i", proj, proj)
        np.minimum(self.lower, proj.min(axis=0), out=self.lower)
        np.maximum(self.upper, proj.max(axis=0), out=self.upper)
        self.goal_dist[sl] = goal_dist
        self.parent[sl] = parents
        if actions is not None:
            self.actions[sl] = actions
        self.error[sl] = errors
        self.random_accepted[sl] = random_accepted
        self.size += m
        return np.arange(n, n + m)

    def path_to(self, node):
        path = []
        while node >= 0:
            path.append(node)
            node = self.parent[node]
        return np.asarray(path[::-1], dtype=np.int64)


def _sample_candidates(sample_actions, states, num_k, rng, action_dim):
    """(actions (E*K, A), num_steps (E*K,)) for E extension origins ``states`` (E, S): one
    batched draw if the sampler offers ``batched``, else one call per origin."""
    batched = getattr(sample_actions, "batched", None)
    if batched is not None:
        actions, steps = batched(states, num_k, rng)
    else:
        parts = [sample_actions(s, num_k, rng) for s in states]
        actions = np.concatenate([np.asarray(a, dtype=float).reshape(num_k, action_dim)
                                  for a, _ in parts])
        steps = np.concatenate([np.asarray(k, dtype=np.int64).reshape(num_k) for _, k in parts])
    actions = np.asarray(actions, dtype=float).reshape(len(states) * num_k, action_dim)
    steps = np.asarray(steps, dtype=np.int64).reshape(len(states) * num_k)
    return actions, steps


def _sample_targets(sample_target, m, rng, tree, margin):
    """(m, P) random targets (one batched draw where the sampler allows it)."""
    if sample_target is None:
        lo, hi = tree.lower - margin, tree.upper + margin
        return rng.uniform(lo, hi, size=(m, lo.size))
    batched = getattr(sample_target, "batched", None)
    if batched is not None:
        return np.asarray(batched(rng, m), dtype=float).reshape(m, -1)
    return np.stack([np.asarray(sample_target(rng), dtype=float) for _ in range(m)])


def _closest_node(tree, rule: str) -> int:
    """The node closest to the goal: among the added nodes (``"tree"``, the original's
    approximate solution; the root when nothing was added) or among all (``"with_root"``)."""
    first = 1 if rule == "tree" and tree.size > 1 else 0
    return first + int(np.argmin(tree.goal_dist[first:tree.size]))


def _group_all(values, counts):
    """Per group of consecutive ``counts`` (all >= 1) entries: are all ``values`` True? (G,)"""
    if values.size == len(counts):
        return values
    return np.logical_and.reduceat(values, np.cumsum(counts) - counts)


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
            :mod:`focus_drake.planning.sampling`; if it has an attribute
            ``batched(states (E, S), K, rng) -> (actions (E*K, A), num_steps (E*K,))`` that is
            used for a whole round.
        rng: a numpy Generator or a seed.
        projection: ``(B, S) -> (B, P)`` for nearest-neighbour search; default
            :func:`~focus_drake.planning.sampling.default_projection` (rope: centroid + grippers).
        sample_target: ``rng -> (P,)`` random targets (optionally with ``batched(rng, m) ->
            (m, P)``); default: uniform in the tree's bounding box grown by
            ``config.target_margin``.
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
    config.check_d_max(mde)
    d_max = config.d_max
    ref = list(domain.action_reference_indices)
    num_k = config.num_candidates
    stats = PlanStats(extensions_per_round=config.extensions_per_round)

    t0 = time.perf_counter()
    start_proj = np.asarray(projection(start[None]), dtype=float)
    # Multi-step candidates add one node per step; the tree grows when it must.
    tree = _Tree(1 + config.max_extensions, domain.state_dim, domain.action_dim,
                 start_proj.shape[1])
    tree.add_many(start[None], start_proj, np.asarray(domain.goal_distance(start[None], goal),
                                                      dtype=float), [-1], None, [np.nan], [False])
    goal_node = 0 if bool(domain.goal_reached(start[None], goal)[0]) else -1
    rejections_in_a_row = 0
    limit = config.not_progressing_extensions
    in_a_row = config.not_progressing == "in_a_row"
    stats.stop_reason = "goal_reached" if goal_node >= 0 else "max_extensions"

    while goal_node < 0 and stats.extensions < config.max_extensions:
        if time.perf_counter() - t0 > config.time_limit_s:
            stats.stop_reason = "time_limit"
            break
        # A round never overshoots the extension budget or the "not progressing" limit, so
        # both stop after exactly as many extensions as in the sequential planner. Under the
        # original's rule the limit only matters while nothing was accepted (then
        # rejections_in_a_row == extensions).
        num_e = min(config.extensions_per_round, config.max_extensions - stats.extensions)
        if in_a_row or stats.accepted_extensions == 0:
            num_e = min(num_e, limit - rejections_in_a_row)
        stats.extensions += num_e
        stats.rounds += 1
        result = _extend_round(tree, num_e, goal, dynamics, mde, feasible, sample_actions,
                               domain, config, rng, projection, sample_target, d_max, ref,
                               num_k, stats)
        accepted, reached_node = result
        if accepted.any():
            last = int(np.flatnonzero(accepted)[-1])
            rejections_in_a_row = num_e - 1 - last
        else:
            rejections_in_a_row += num_e
        stats.accepted_extensions += int(accepted.sum())
        if reached_node >= 0:
            goal_node = reached_node
            stats.stop_reason = "goal_reached"
            break
        if rejections_in_a_row >= limit and (in_a_row or stats.accepted_extensions == 0):
            stats.stop_reason = "not_progressing"
            break

    stats.planning_seconds = time.perf_counter() - t0
    stats.tree_size = tree.size
    end_node = goal_node if goal_node >= 0 else _closest_node(tree, config.closest_node)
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
            rng=rng, action_norm=action_norm, parallel=config.smoothing_parallel,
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


def _extend_round(tree, num_e, goal, dynamics, mde, feasible, sample_actions, domain, config,
                  rng, projection, sample_target, d_max, ref, num_k, stats):
    """One round of ``num_e`` extensions against the tree as it stands (see the module
    docstring). Returns (accepted (E,) bool, index of the first new node in the goal or -1)."""
    # -- random draws, in a fixed order and unconditionally (flags do not shift the stream)
    toward_goal = rng.random(num_e) < config.goal_bias
    random_accept = (rng.random(num_e) < config.random_accept_prob) & config.random_accepts
    n = tree.size
    nearest = np.empty(num_e, dtype=np.int64)
    rand_rows = np.flatnonzero(~toward_goal)
    targets = None
    if toward_goal.any():
        nearest[toward_goal] = int(np.argmin(tree.goal_dist[:n]))
    if rand_rows.size:
        targets = _sample_targets(sample_target, rand_rows.size, rng, tree, config.target_margin)
        # |p - t|^2 up to the constant |t|^2: one (m, n) matrix product for all queries.
        d = tree.proj_sqnorm[None, :n] - 2.0 * (targets @ tree.proj[:n].T)
        nearest[rand_rows] = np.argmin(d, axis=1)

    # -- propagate all E x K candidates, one dynamics call per step ------------------------
    origins = tree.states[nearest]  # (E, S)
    first_actions, num_steps = _sample_candidates(sample_actions, origins, num_k, rng,
                                                  domain.action_dim)
    if num_steps.min() < 1:
        raise ValueError(f"plan: sample_actions returned num_steps {num_steps.min()} (< 1)")
    b = num_e * num_k
    state0 = np.repeat(origins, num_k, axis=0)  # (B, S)
    max_steps = int(num_steps.max())
    step_states = np.full((max_steps, b, domain.state_dim), np.nan)
    step_actions = np.empty((max_steps, b, domain.action_dim))
    # An extension toward a random target uses only its first random_target_candidates
    # candidates (all K are drawn either way, so the random stream does not depend on it).
    used = np.ones((num_e, num_k), dtype=bool)
    if config.random_target_candidates is not None:
        used[~toward_goal, min(config.random_target_candidates, num_k):] = False
    used = used.reshape(b)
    alive = used.copy()
    if max_steps == 1:
        if used.all():
            x_next = np.asarray(dynamics.predict(state0, first_actions), dtype=float).reshape(b, -1)
        else:
            sel = np.flatnonzero(used)
            x_next = np.full((b, domain.state_dim), np.nan)
            x_next[sel] = np.asarray(dynamics.predict(state0[sel], first_actions[sel]),
                                     dtype=float).reshape(sel.size, -1)
        stats.dynamics_calls += 1
        stats.propagations += int(used.sum())
        step_states[0] = x_next
        step_actions[0] = first_actions
        # A model that diverges (NaN/inf) makes the candidate invalid, never the tree.
        alive = used & np.isfinite(x_next).all(axis=1)
        ends = x_next
    else:
        displacement = first_actions - state0[:, ref]
        ends = state0.copy()
        for step in range(max_steps):
            idx = np.flatnonzero(alive & (num_steps > step))
            if idx.size == 0:
                break
            x = ends[idx]
            u = first_actions[idx] if step == 0 else x[:, ref] + displacement[idx]
            x_next = np.asarray(dynamics.predict(x, u), dtype=float).reshape(idx.size, -1)
            stats.dynamics_calls += 1
            stats.propagations += idx.size
            alive[idx] = np.isfinite(x_next).all(axis=1)
            ends[idx] = x_next
            step_states[step, idx] = x_next
            step_actions[step, idx] = u

    # -- rank each extension's candidates by the distance of their end to its target -------
    score = np.full((num_e, num_k), np.inf)
    ends3 = ends.reshape(num_e, num_k, -1)
    if toward_goal.any():
        g = np.flatnonzero(toward_goal)
        score[g] = np.asarray(domain.goal_distance(ends3[g].reshape(g.size * num_k, -1), goal),
                              dtype=float).reshape(g.size, num_k)
    if rand_rows.size:
        pe = np.asarray(projection(ends3[rand_rows].reshape(rand_rows.size * num_k, -1)),
                        dtype=float).reshape(rand_rows.size, num_k, -1)
        score[rand_rows] = ((pe - targets[:, None, :]) ** 2).sum(axis=2)
    alive2 = alive.reshape(num_e, num_k) & ~np.isnan(score)
    score[~alive2] = np.inf
    order = np.argsort(score, axis=1, kind="stable")  # ties: the lower candidate index
    num_alive = alive2.sum(axis=1)

    # -- lazy checks, in rank order until one passes ------------------------------------
    step_errors = np.full((max_steps, b), np.nan)
    step_under = np.ones((max_steps, b), dtype=bool)
    checks = _Checks(state0, step_states, step_actions, num_steps, step_errors, step_under,
                     feasible, mde, d_max, stats)
    # MDE input: the parent node's predicted error (0 at the root; planning.mde_inputs)
    checks.parent_errors = np.repeat(node_previous_errors(tree.error[nearest]), num_k)
    chosen = np.full(num_e, -1, dtype=np.int64)
    pos = np.zeros(num_e, dtype=np.int64)  # rank of the next candidate to check
    pending = np.flatnonzero(num_alive > 0)
    if config.lazy_checks:
        # Start near the expected number of checks until a pass (from this plan's rounds so
        # far: candidates checked per accepted extension), then grow 4x per check round.
        expected = (stats.checked_candidates + 1) / (stats.accepted_extensions + 1)
        chunk = int(min(num_k, 2 ** np.floor(np.log2(max(expected, 1.0)))))
    else:
        chunk = num_k
    while pending.size:
        # The early checks (cheap feasibility, MDE) scan each pending extension's candidates
        # until a chunk holds one that passes them ...
        hit_ext, hit_cand = [], []
        searching = pending
        while searching.size:
            counts = np.minimum(chunk, num_alive[searching] - pos[searching])
            ext = np.repeat(searching, counts)
            offsets = np.arange(ext.size) - np.repeat(np.cumsum(counts) - counts, counts)
            cand = ext * num_k + order[ext, pos[ext] + offsets]  # flat, in rank order
            passed = checks.early(cand, random_accept[ext])
            stats.checked_candidates += cand.size
            pos[searching] += counts
            hits = np.flatnonzero(passed)
            hit_ext.append(ext[hits])
            hit_cand.append(cand[hits])
            found = np.zeros(num_e, dtype=bool)
            found[ext[hits]] = True
            searching = searching[~found[searching] & (pos[searching] < num_alive[searching])]
            chunk = min(4 * chunk, num_k)
        # ... then the expensive checks (inverse kinematics) run once over every candidate
        # that passed the early ones; the best of those passing is chosen.
        hit_ext, hit_cand = np.concatenate(hit_ext), np.concatenate(hit_cand)
        if hit_cand.size:
            ok = checks.deferred(hit_cand)
            # Hits are grouped by extension in rank order: the first passing one is the best.
            first_ext, first_at = np.unique(hit_ext[ok], return_index=True)
            chosen[first_ext] = hit_cand[ok][first_at]
        retry = np.unique(hit_ext)
        retry = retry[(chosen[retry] < 0) & (pos[retry] < num_alive[retry])]
        pending = retry
    accepted = chosen >= 0
    if not accepted.any():
        return accepted, -1

    # -- insert the chosen edges (every step of a multi-step candidate is a node) ----------
    c = chosen[accepted]
    lengths = num_steps[c]
    total = int(lengths.sum())
    cand_rep = np.repeat(c, lengths)
    first_of = np.cumsum(lengths) - lengths
    step_idx = np.arange(total) - np.repeat(first_of, lengths)
    new_states = step_states[step_idx, cand_rep]
    new_under = step_under[step_idx, cand_rep]
    base = tree.size
    parents = base + np.arange(total) - 1
    parents[first_of] = nearest[c // num_k]
    new_proj = np.asarray(projection(new_states), dtype=float).reshape(total, -1)
    new_goal = np.asarray(domain.goal_distance(new_states, goal), dtype=float).reshape(total)
    reached = np.asarray(domain.goal_reached(new_states, goal), dtype=bool).reshape(total)
    stats.random_accepts += int((~new_under).sum())
    tree.add_many(new_states, new_proj, new_goal, parents, step_actions[step_idx, cand_rep],
                  step_errors[step_idx, cand_rep], ~new_under)
    hit = np.flatnonzero(reached)
    return accepted, (base + int(hit[0])) if hit.size else -1


def feasibility_stages(feasible) -> tuple:
    """The stages of a feasibility callable: ``feasible.stages`` if it has them (callables
    with the same signature, each applied to the survivors of the previous; together equal
    to ``feasible``), else ``(feasible,)``; () for None."""
    if feasible is None:
        return ()
    return tuple(getattr(feasible, "stages", None) or (feasible,))


class _Checks:
    """The validity checks of one round's candidates (flat indices into the round's E x K),
    split so that the expensive feasibility stages run only once per extension and pass:

    * ``early(cand, random_accept)``: the first feasibility stage (rope: workspace, stretch,
      obstacles) at every step, then the MDE at every step of the survivors: feasible and
      (under d_max or a random accept). Records the MDE's errors.
    * ``deferred(cand)``: the later feasibility stages (rope: inverse kinematics) at every
      step, each on the survivors of the one before.

    A candidate is valid if it passes both; the order only decides how much is computed.
    """

    def __init__(self, state0, step_states, step_actions, num_steps, step_errors, step_under,
                 feasible, mde, d_max, stats):
        self.state0, self.step_states, self.step_actions = state0, step_states, step_actions
        self.num_steps, self.step_errors, self.step_under = num_steps, step_errors, step_under
        self.stages = feasibility_stages(feasible)
        self.mde, self.d_max, self.stats = mde, d_max, stats
        self.parent_errors = np.zeros(len(state0))  # the MDE's previous-error input per candidate

    def _pairs(self, cand):
        """(lengths, step, candidate, state, action, next state) of every step of ``cand``."""
        lengths = self.num_steps[cand]
        if int(lengths.max()) == 1:
            steps = np.zeros(cand.size, dtype=np.int64)
            pair_cand = cand
            x = self.state0[cand]
        else:
            pair_cand = np.repeat(cand, lengths)
            steps = np.arange(pair_cand.size) - np.repeat(np.cumsum(lengths) - lengths,
                                                          lengths)
            x = np.where((steps == 0)[:, None], self.state0[pair_cand],
                         self.step_states[np.maximum(steps - 1, 0), pair_cand])
        return (lengths, steps, pair_cand, x, self.step_actions[steps, pair_cand],
                self.step_states[steps, pair_cand])

    @staticmethod
    def _stage(stage, ok, lengths, x, u, x_next):
        """Apply one feasibility stage to the steps of the candidates still ``ok``."""
        sel = np.flatnonzero(np.repeat(ok, lengths))
        if sel.size == 0:
            return ok, 0
        good = np.ones(len(x), dtype=bool)
        good[sel] = np.asarray(stage(x[sel], u[sel], x_next[sel]), dtype=bool).reshape(sel.size)
        return ok & _group_all(good, lengths), sel.size

    def early(self, cand, random_accept):
        lengths, steps, pair_cand, x, u, x_next = self._pairs(cand)
        ok = np.ones(cand.size, dtype=bool)
        if self.stages:
            ok, n = self._stage(self.stages[0], ok, lengths, x, u, x_next)
            self.stats.feasibility_checks += n
        if self.mde is None:
            return ok
        sel = np.flatnonzero(np.repeat(ok, lengths))
        if sel.size == 0:
            return ok
        # The steps of each candidate are consecutive in sel: each reads the error before it.
        err = chained_errors(self.mde, x[sel], u[sel], x_next[sel], lengths[ok],
                             self.parent_errors[cand[ok]])
        self.stats.mde_edges += sel.size
        under = err < self.d_max
        self.stats.mde_rejections += int((~under).sum())
        self.step_errors[steps[sel], pair_cand[sel]] = err
        self.step_under[steps[sel], pair_cand[sel]] = under
        pair_under = np.ones(pair_cand.size, dtype=bool)
        pair_under[sel] = under
        return ok & (_group_all(pair_under, lengths) | random_accept)

    def deferred(self, cand):
        ok = np.ones(cand.size, dtype=bool)
        if len(self.stages) < 2:
            return ok
        lengths, _, _, x, u, x_next = self._pairs(cand)
        for stage in self.stages[1:]:
            ok, _ = self._stage(stage, ok, lengths, x, u, x_next)
        return ok


def _grow(tree: _Tree, capacity: int) -> None:
    for name in ("states", "actions", "proj", "parent", "error", "random_accepted", "goal_dist",
                 "proj_sqnorm"):
        old = getattr(tree, name)
        fill = {"parent": -1, "random_accepted": False, "actions": np.nan, "error": np.nan}
        new = np.full((capacity,) + old.shape[1:], fill.get(name, 0), dtype=old.dtype)
        new[: tree.size] = old[: tree.size]
        setattr(tree, name, new)
