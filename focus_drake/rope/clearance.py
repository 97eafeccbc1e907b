"""Exact clearance between a rope station's rope and its static scene (Drake signed distance).

The learned model and the MDE are not involved: distances come from SceneGraph's signed-distance
queries between the rope's capsule links and the scene's collision geometries (the engine bay,
the scenario's obstacles; every body welded to the world except the robot), so "the rope stays
5 cm from every surface" is a fact of the simulated geometry, not of a voxel grid.

- :class:`SceneClearance` answers for one instant: the rope's clearance (surface to surface, m;
  negative = penetration), the nearest scene geometry, and the distance to each snag feature
  (collision geometries named ``snag_*``: hooks, lips, pulleys a touching rope can catch on).
- :class:`ClearanceRecorder` is a Simulator monitor that keeps the minimum along a simulation,
  so an executed action's whole motion and settle are covered, not only its end.
- :func:`run_path` executes a sequence of gripper waypoints in the real station (as the robot's
  controller would, in steps of at most the planner's displacement) and reports the start
  clearance, the minimum clearance along the path and whether the rope reached the goal.

Used by ``experiments/scenario_clearance.py`` (the per-task table in docs/scenarios.md) and the
scenario tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SNAG_PREFIX = "snag_"
# Pairs further apart than this are not reported by Drake's broad phase: beyond it the rope
# counts as "at least this far" (the clearances of interest are a few centimetres).
MAX_DISTANCE = 0.5


@dataclass(frozen=True)
class Clearance:
    """The rope's clearance at one instant: the smallest surface-to-surface distance (m) to the
    scene, the scene geometry where it occurs, and the distance to each snag feature."""

    distance: float
    geometry: str
    snags: dict = field(default_factory=dict)
    time: float = float("nan")  # simulated time (s) of the measurement
    link: int = -1  # the rope link (0 = the left end's) where it occurs


class SceneClearance:
    """Signed distances between a station's rope and its static scene.

    ``station``: a built :class:`~focus_drake.rope.station_parts.RopeStation`. The scene is every
    collision geometry on a body welded to the world, minus the robot's (its base is welded too).
    """

    def __init__(self, station):
        plant, scene_graph = station.plant, station.scene_graph
        self.station = station
        inspector = scene_graph.model_inspector()
        robot = station.robot_instance
        self.scene = {}
        for body in plant.GetBodiesWeldedTo(plant.world_body()):
            if robot is not None and body.model_instance() == robot:
                continue
            for gid in plant.GetCollisionGeometriesForBody(body):
                self.scene[gid] = inspector.GetName(gid).split("::")[-1]
        if not self.scene:
            raise ValueError(f"{station.scenario.name}: the scene has no static collision geometry")
        self.rope = {gid: i for i, gid in enumerate(station.rope.collision_geometries)}
        self.rope_radius = float(station.rope.config.radius)
        self.snag_names = sorted({n for n in self.scene.values() if n.startswith(SNAG_PREFIX)})

    def _query(self, root_context):
        sg = self.station.scene_graph
        return sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(root_context))

    def rope_clearance(self, root_context) -> Clearance:
        """The rope's clearance now (``root_context``: the station's or its enclosing diagram's)."""
        pairs = self._query(root_context).ComputeSignedDistancePairwiseClosestPoints(MAX_DISTANCE)
        best, where, link = MAX_DISTANCE, "", -1
        snags = {name: MAX_DISTANCE for name in self.snag_names}
        for pair in pairs:
            a, b = pair.id_A, pair.id_B
            if a in self.rope and b in self.scene:
                other, i = self.scene[b], self.rope[a]
            elif b in self.rope and a in self.scene:
                other, i = self.scene[a], self.rope[b]
            else:
                continue
            d = float(pair.distance)
            if d < best:
                best, where, link = d, other, i
            if other in snags and d < snags[other]:
                snags[other] = d
        return Clearance(best, where, snags, root_context.get_time(), link)

    def point_clearance(self, root_context, points) -> np.ndarray:
        """(n,) distance (m) from each point to the nearest scene surface (negative inside)."""
        query = self._query(root_context)
        out = []
        for p in np.atleast_2d(np.asarray(points, float)):
            results = query.ComputeSignedDistanceToPoint(p, MAX_DISTANCE)
            ds = [r.distance for r in results if r.id_G in self.scene]
            out.append(min(ds) if ds else MAX_DISTANCE)
        return np.asarray(out, float)


class ClearanceRecorder:
    """A Simulator monitor keeping the rope's minimum clearance (and per snag feature) over every
    ``every``-th simulation step. ``simulator.set_monitor(recorder)``; read ``minimum``."""

    def __init__(self, clearance: SceneClearance, every: int = 2):
        self.clearance = clearance
        self.every = max(1, int(every))
        self._count = 0
        self.reset()

    def reset(self) -> None:
        self.minimum = Clearance(MAX_DISTANCE, "", {n: MAX_DISTANCE for n in self.clearance.snag_names})
        self.samples = 0

    def observe(self, root_context) -> Clearance:
        c = self.clearance.rope_clearance(root_context)
        self.samples += 1
        snags = {n: min(v, c.snags[n]) for n, v in self.minimum.snags.items()}
        best = c if c.distance < self.minimum.distance else self.minimum
        self.minimum = Clearance(best.distance, best.geometry, snags, best.time, best.link)
        return c

    def __call__(self, root_context):
        from pydrake.systems.framework import EventStatus

        self._count += 1
        if self._count % self.every == 0:
            self.observe(root_context)
        return EventStatus.Succeeded()


def path_actions(start, waypoints, max_step: float) -> np.ndarray:
    """Gripper actions (k, 6) that visit ``waypoints`` (each 6: left xyz, right xyz) from
    ``start`` (6) in straight pieces of at most ``max_step`` per gripper: the planner's action
    space (random_actions.max_displacement), so the path is one the planner could find."""
    current = np.asarray(start, float).reshape(6)
    out = []
    for w in np.atleast_2d(np.asarray(waypoints, float)):
        w = w.reshape(6)
        longest = max(np.linalg.norm(w[:3] - current[:3]), np.linalg.norm(w[3:] - current[3:]))
        k = max(1, int(np.ceil(longest / max_step - 1e-9)))
        for i in range(1, k + 1):
            out.append(current + (w - current) * i / k)
        current = w
    return np.asarray(out, float).reshape(-1, 6)


def load_witness_paths(path, scenario_name: str) -> dict:
    """{task name: (k, 6) waypoints} of a witness-path YAML file::

        scenario: target_rope_bay2
        paths:
          front_slot:
            - [[0.765, 0.34, 1.00], [0.765, 0.06, 1.00]]   # [left xyz], [right xyz], m

    ValueError (one line naming the file and the field) for a missing file, another scenario
    or a malformed entry."""
    from pathlib import Path

    from focus_drake.checks.fields import load_yaml

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no witness-path file for scenario '{scenario_name}'")
    data = load_yaml(path.read_text())
    if not isinstance(data, dict) or data.get("scenario") != scenario_name:
        raise ValueError(f"{path}: scenario: must be '{scenario_name}'")
    if not isinstance(data.get("paths"), dict):
        raise ValueError(f"{path}: paths: expected a mapping of task name to waypoints")
    return {str(name): _waypoints(path, f"paths.{name}", w) for name, w in data["paths"].items()}


def _waypoints(path, where: str, waypoints) -> np.ndarray:
    try:
        w = np.asarray([np.concatenate([left, right]) for left, right in waypoints], float)
    except (TypeError, ValueError):
        w = np.zeros((0, 5))
    if w.ndim != 2 or w.shape[1] != 6 or len(w) == 0 or not np.all(np.isfinite(w)):
        raise ValueError(f"{path}: {where}: expected a list of [[left x, y, z], [right x, y, z]]")
    return w


def load_snag_checks(path, scenario_name: str) -> dict:
    """{name: {"task", "feature", "drop" (k, 6), "pull" (m, 6)}} of a witness-path file's
    ``snags`` block (empty if it has none); ValueError naming the field otherwise."""
    from pathlib import Path

    from focus_drake.checks.fields import load_yaml

    load_witness_paths(path, scenario_name)  # the same file checks
    data = load_yaml(Path(path).read_text())
    out = {}
    for name, entry in (data.get("snags") or {}).items():
        where = f"snags.{name}"
        if not isinstance(entry, dict) or set(entry) != {"task", "feature", "drop", "pull"}:
            raise ValueError(f"{path}: {where}: expected the fields task, feature, drop, pull")
        if not str(entry["feature"]).startswith(SNAG_PREFIX):
            raise ValueError(f"{path}: {where}.feature: must name a {SNAG_PREFIX}* geometry, got {entry['feature']!r}")
        out[str(name)] = {"task": str(entry["task"]), "feature": str(entry["feature"]),
                          "drop": _waypoints(path, f"{where}.drop", entry["drop"]),
                          "pull": _waypoints(path, f"{where}.pull", entry["pull"])}
    return out


@dataclass
class PathResult:
    """What :func:`run_path` measured (distances in m)."""

    task: str
    start_clearance: Clearance
    path_clearance: Clearance  # the minimum over the whole execution, start included
    goal_distance: float  # the closest goal rope point's distance to the goal at the end
    reached: bool
    actions: int
    refused: list  # (action index, reason) of actions the environment refused
    contact: bool  # the rope touched the scene during any action (the contact sensor)


def run_path(env, task, waypoints, every: int = 2) -> PathResult:
    """Reset ``env`` (a target :class:`~focus_drake.rope.env.RopeEnvironment`) to ``task``'s
    start, execute ``waypoints`` (see :func:`path_actions`), and measure the clearance along it
    with a :class:`ClearanceRecorder` sampling every ``every`` plant steps."""
    clearance = SceneClearance(env.station)
    state = env.reset_to_task(task)
    start = clearance.rope_clearance(env.context)
    recorder = ClearanceRecorder(clearance, every)
    recorder.observe(env.context)
    env.simulator.set_monitor(recorder)
    refused, contact = [], False
    actions = path_actions(state[-6:], waypoints, env.scenario.random_actions.max_displacement)
    try:
        for i, a in enumerate(actions):
            t = env.step(a)
            contact |= bool(t.contact)
            if not t.feasible:
                refused.append((i, t.reason))
        recorder.observe(env.context)
    finally:
        env.simulator.clear_monitor()
    final = env.observe()
    domain = env.domain
    goal_points = final[list(domain.goal_indices)].reshape(-1, 3)
    goal_distance = float(np.linalg.norm(goal_points - np.asarray(task.goal), axis=1).min())
    return PathResult(task.name, start, recorder.minimum, goal_distance,
                      goal_distance < domain.goal_tolerance, len(actions), refused, contact)
