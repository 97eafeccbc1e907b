"""Compact records of an episode's plans, for replays (``focus-drake view --run DIR --episode N``).

One ``plans_NNNNNN.npz`` per episode next to its data (``plans/`` in an online run folder),
written atomically. Per plan, in the order the plans were made (plan k is the episode's
attempt k, so the transitions with ``attempt == k`` executed it):

* the RRT tree as its nodes' points (``Domain.node_point``; rope: the centroid, water: the
  controlled container, m), parents (-1 at the root) and
  the MDE's predicted error of the edge into each node (NaN without an MDE): a few tens of kB
  per plan where the full tree states would be megabytes;
* the plan: its actions (T, A) and predicted states (T + 1, S);
* whether it reached the goal in the model.

Pure numpy (no Drake): the online loop writes these, the replay reads them.
"""

from pathlib import Path

import numpy as np

from focus_drake.data import atomic_save_npz, read_npz


def plans_path(folder, index: int) -> Path:
    return Path(folder) / f"plans_{int(index):06d}.npz"


def save_episode_plans(folder, index: int, plans, domain) -> Path:
    """Write the plans (``focus_drake.planning.rrt.Plan`` objects) of episode ``index``."""
    return save_plans(plans_path(folder, index), plans, domain)


def save_plans(path, plans, domain) -> Path:
    """Write the plans (``focus_drake.planning.rrt.Plan`` objects) of one episode to ``path``."""
    nodes, steps = [], []
    points, parents, errors, states, actions, reached = [], [], [], [], [], []
    S, A = domain.state_dim, domain.action_dim
    for p in plans:
        if p.tree_states is not None and p.tree_parents is not None and len(p.tree_states):
            tree = np.asarray(p.tree_states, float).reshape(-1, S)
            points.append(domain.node_point(tree))
            parents.append(np.asarray(p.tree_parents, np.int64).reshape(-1))
            err = (np.full(len(tree), np.nan) if p.tree_errors is None
                   else np.asarray(p.tree_errors, float).reshape(-1))
            errors.append(err)
            nodes.append(len(tree))
        else:
            nodes.append(0)
        a = np.asarray(p.actions, float).reshape(-1, A)
        actions.append(a)
        states.append(np.asarray(p.states, float).reshape(-1, S))
        steps.append(len(a))
        reached.append(bool(p.reached_goal))

    def cat(parts, shape):
        return np.concatenate(parts) if parts else np.zeros(shape)

    path = Path(path)
    atomic_save_npz(
        path, tree_nodes=np.asarray(nodes, np.int64),
        plan_steps=np.asarray(steps, np.int64), tree_points=cat(points, (0, 3)),
        tree_parents=cat(parents, (0,)).astype(np.int64), tree_errors=cat(errors, (0,)),
        plan_states=cat(states, (0, S)), plan_actions=cat(actions, (0, A)),
        reached_goal=np.asarray(reached, bool))
    return path


def load_episode_plans(path) -> list[dict]:
    """The plans of one episode file: dicts with ``tree_points``, ``tree_parents``,
    ``tree_errors``, ``actions``, ``states``, ``reached_goal``."""
    d = read_npz(Path(path), "plan record")
    out, n0, s0, x0 = [], 0, 0, 0
    for nodes, steps, reached in zip(d["tree_nodes"], d["plan_steps"], d["reached_goal"]):
        nodes, steps = int(nodes), int(steps)
        out.append({
            "tree_points": d["tree_points"][n0:n0 + nodes],
            "tree_parents": d["tree_parents"][n0:n0 + nodes],
            "tree_errors": d["tree_errors"][n0:n0 + nodes],
            "actions": d["plan_actions"][s0:s0 + steps],
            "states": d["plan_states"][x0:x0 + steps + 1],
            "reached_goal": bool(reached),
        })
        n0, s0, x0 = n0 + nodes, s0 + steps, x0 + steps + 1
    return out
