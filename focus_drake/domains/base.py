"""The domain interface (pure numpy/torch, no Drake).

States and actions are flat float vectors. A domain says which slices of the state are
positions to be expressed relative to a reference point (the rope centroid), which part of the
state an action is relative to (the grippers' current positions), how far apart two states are
(the model-error distance d), and when a state reaches a goal.

Every function here accepts batched arrays (leading batch dimension) and works on numpy arrays
and torch tensors alike unless stated otherwise.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

_REGISTRY: dict[str, Callable[[], "Domain"]] = {}


def register_domain(name: str, factory: Callable[[], "Domain"]) -> None:
    _REGISTRY[name] = factory


def get_domain(name: str, **parameters) -> "Domain":
    """The domain called ``name`` ("rope", "water"), with its factory's ``parameters`` (rope:
    ``num_points``; water: ``distance_weights``; none: the defaults).

    A name in the domain table (:mod:`focus_drake.domains.table`) imports its ``domain`` module
    on first use (it registers itself), so this base module imports no concrete domain (no
    import cycle) and a domain that is never asked for is never imported. Unknown:
    :class:`~focus_drake.errors.UnknownDomainError`, one line naming the known ones."""
    from focus_drake.domains.table import DOMAIN_TABLE, resolve, unknown_domain

    if name not in _REGISTRY and isinstance(name, str) and name in DOMAIN_TABLE:
        resolve(DOMAIN_TABLE[name].domain)  # registers itself on import
    if name not in _REGISTRY:
        raise unknown_domain(name, [*DOMAIN_TABLE, *(n for n in _REGISTRY if n not in DOMAIN_TABLE)])
    return _REGISTRY[name](**parameters)


# Domain fields that are not parameters of what a model of the domain means: labels, and the
# fallback thresholds (a checkpoint's calibrated gamma / d_max are stored with it separately).
NOT_PARAMETERS = ("name", "state_names", "gamma", "d_max", "d_max_ratio", "extra")


def _plain(value):
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _tuples(value):
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def _norm(x, axis=-1):
    if isinstance(x, np.ndarray):
        return np.linalg.norm(x, axis=axis)
    return x.norm(dim=axis)



def unit_suffix(unit: str, brackets: bool = False) -> str:
    """What follows a number (" m") or a label (" (m)") for ``unit``; "" for none (a unitless
    error: the watering's weighted mix)."""
    if not unit:
        return ""
    return f" ({unit})" if brackets else f" {unit}"


@dataclass(frozen=True)
class Domain:
    """Everything task-specific that the generic cores need.

    Attributes:
        name: "rope" or "water".
        state_dim, action_dim: sizes of the flat state and action vectors.
        state_names: one label per state entry (for logs and plots).
        gamma: FOCUS threshold on the model error (paper: 0.08 rope, 0.10 water).
        d_max: planner threshold on the MDE's predicted error (0.08 rope, original 0.04; 0.07 water).
        centred_position_slices: state slices holding 3-D points, stored as (x, y, z) triples,
            that the dynamics model sees relative to ``reference_point`` (the rope centroid).
        action_reference_indices: for each action entry, the state entry it is a target for;
            the model sees ``action - state[action_reference_indices]``.
        distance_weights: per-entry weights of the state entries that make up the model-error
            distance (see :meth:`distance`).
        d_max_ratio: the original's d_max / gamma; a checkpoint's calibrated d_max is its
            calibrated gamma times this (rope 0.5, water 0.7).
    """

    name: str
    state_dim: int
    action_dim: int
    state_names: tuple[str, ...]
    gamma: float
    d_max: float
    centred_position_slices: tuple[tuple[int, int], ...]
    reference_slice: tuple[int, int]
    action_reference_indices: tuple[int, ...]
    distance_kind: str = "l2"  # "l2" over distance_indices, or "weighted_l1"
    distance_indices: tuple[int, ...] = ()
    distance_weights: tuple[float, ...] = ()
    goal_indices: tuple[int, ...] = ()
    goal_tolerance: float = 0.045
    # d_max / gamma of the original implementation: a calibrated d_max is gamma x this ratio
    # (focus_drake.learning.thresholds; rope 0.04 / 0.08, water 0.07 / 0.10).
    d_max_ratio: float = 0.5
    extra: dict = field(default_factory=dict, compare=False, hash=False)

    # -- parameters (stored with checkpoints and datasets) -------------------------------
    def parameters(self) -> dict:
        """The fields that define what a model of this domain means (state layout, model-error
        distance and its weights, goal test), as plain JSON-like values; not the labels and not
        gamma / d_max."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.compare and f.name not in NOT_PARAMETERS}

    def with_parameters(self, parameters: dict) -> "Domain":
        """This domain with ``parameters`` (as :meth:`parameters` gives them) replacing its own.
        Raises KeyError naming an entry the domain does not have."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(parameters) - known)
        if unknown:
            raise KeyError(f"{self.name} domain has no parameters {unknown}")
        changed = {k: _tuples(v) for k, v in parameters.items() if _plain(getattr(self, k)) != v}
        return dataclasses.replace(self, **changed) if changed else self

    # -- model error -------------------------------------------------------------------
    @property
    def error_unit(self) -> str:
        """Unit of the model error for reports and axis labels: "m" for an L2 distance over
        positions, "" for a weighted mix of quantities (water)."""
        return "m" if self.distance_kind == "l2" else ""

    def distance(self, predicted, observed):
        """Model-error distance d(s1, s2) between batched states (B, state_dim) -> (B,).

        Rope: L2 norm of the rope-point difference over the full 3N-vector of the N rope points (the paper's e).
        Water: weighted sum of absolute differences.
        """
        idx = list(self.distance_indices)
        diff = predicted[..., idx] - observed[..., idx]
        if self.distance_kind == "l2":
            return _norm(diff)
        weights = self.distance_weights
        if isinstance(diff, np.ndarray):
            return (np.abs(diff) * np.asarray(weights)).sum(axis=-1)
        import torch

        w = torch.as_tensor(weights, dtype=diff.dtype, device=diff.device)
        return (diff.abs() * w).sum(dim=-1)

    # -- features for the dynamics model --------------------------------------------------
    def reference_point(self, states):
        """The point the positions are expressed relative to: (B, 3) (rope: centroid)."""
        a, b = self.reference_slice
        pts = states[..., a:b]
        pts = pts.reshape(*pts.shape[:-1], -1, 3)
        return pts.mean(axis=-2) if isinstance(pts, np.ndarray) else pts.mean(dim=-2)

    def centred_state(self, states):
        """States with every position triple shifted by ``-reference_point`` (same shape)."""
        ref = self.reference_point(states)
        out = states.copy() if isinstance(states, np.ndarray) else states.clone()
        for a, b in self.centred_position_slices:
            block = out[..., a:b].reshape(*out.shape[:-1], -1, 3) - ref[..., None, :]
            out[..., a:b] = block.reshape(*out.shape[:-1], b - a)
        return out

    def action_delta(self, states, actions):
        """Action as target-minus-current: ``actions - states[..., action_reference_indices]``."""
        return actions - states[..., list(self.action_reference_indices)]

    # -- goal ----------------------------------------------------------------------------
    # What a printed goal distance is (after its number, through unit_suffix): "m" (the rope's:
    # a distance in space).
    goal_distance_unit = "m"

    def goal_distance(self, states, goal):
        """Distance of batched states to a goal (B,). Rope: min over the middle points of the
        Euclidean distance to the goal point. Override for other goal types."""
        idx = list(self.goal_indices)
        pts = states[..., idx].reshape(*states.shape[:-1], -1, 3)
        goal = np.asarray(goal, dtype=float) if isinstance(pts, np.ndarray) else goal
        d = _norm(pts - goal, axis=-1)
        return d.min(axis=-1) if isinstance(d, np.ndarray) else d.min(dim=-1).values

    def goal_reached(self, states, goal):
        return self.goal_distance(states, goal) < self.goal_tolerance

    # -- parts of the state (the ports of the Drake systems) -----------------------------
    def state_parts(self) -> tuple[tuple[str, int, int], ...]:
        """The state as named consecutive slices ``(name, start, stop)`` covering it in order:
        what a Drake system over this domain's states takes as one input port each (and
        outputs as ``predicted_<name>``), so that its ports match a station's outputs. By
        default one part, ``state``; the rope splits it into ``rope_state`` and
        ``gripper_positions`` (the rope station's ports)."""
        return (("state", 0, self.state_dim),)

    # -- capabilities (what the generic cores ask instead of testing the domain's name) ---
    @property
    def point_chain(self) -> bool:
        """The state starts with a chain of 3-D points held by two grippers (the rope): what the
        dynamics model's gripper frame and conv1d architecture and the yaw / mirror
        augmentations need. False by default."""
        return False

    def crop_spec(self, **settings):
        """The :class:`~focus_drake.voxels.crops.CropSpec` of this domain's MDE voxel crops
        (``settings``: size, resolution, ...), or None for a domain whose MDE reads no voxel
        crop by default (the default; the rope overrides it)."""
        return None

    # -- drawing -------------------------------------------------------------------------
    def node_point(self, states):
        """The world point (m) a state stands at as a node of a planner tree, (B, 3): what the
        plan records store for each tree node and what the replays draw the tree between. By
        default :meth:`reference_point` (rope: the centroid); a domain whose reference point
        does not move with the actions overrides it (water: the controlled container)."""
        return self.reference_point(states)
