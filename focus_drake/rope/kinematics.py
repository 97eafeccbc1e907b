"""Kinematics of the dual-arm robot with Pinocchio and a batched IK solver (no Drake).

``RobotKinematics`` loads the same URDF as the Drake plant. Per configuration it gives the
tool poses and Jacobians through Pinocchio. For the planner it answers, for many gripper-pair
targets at once, "can both tools reach these positions with their held (nominal) orientations
within the joint limits?" by a damped-least-squares IK whose forward kinematics and Jacobians
are computed from the joint placements Pinocchio read from the URDF (an independent
implementation, cross-checked against Pinocchio in the tests). Two backends run the same
algorithm (``IkSettings.backend``):

- ``"numba"`` (default): :func:`focus_drake.rope.ik_kernel.solve_ik`, compiled, item by item
  with per-item early exit; 4-27x faster (most at the planner's small batches);
- ``"numpy"``: the reference, vectorised over the batch: the FK and Jacobians of all B
  configurations together, each iteration solving the B damped 12x12 systems with one batched
  Cholesky; items that converge, or stop making progress, leave the batch early. The tests
  hold the compiled kernel to it (same flags, q to round-off).

The answer is local: an IK from one seed (the nominal configuration by default) either
converges or not, so a target that needs a far-away arm configuration may be missed. Checked
against the controller's straight-line motions from the nominal pose near the edge of the
workspace, 28 of 30 agreed and the two misses were targets reached but refused here (the check
errs on the safe side).

Conventions: q is the 16-vector in ``focus_drake.rope.robot.JOINT_NAMES`` order (the same order
as the Drake plant's positions of the robot instance). Poses are 4x4 homogeneous transforms
of the tool frame in the world. Jacobians map qdot to the tool frame's spatial velocity at its
origin, expressed in the world frame: Drake's convention is rows [w; v] (angular first, as
``CalcJacobianSpatialVelocity``), Pinocchio's LOCAL_WORLD_ALIGNED is [v; w]; ``tool_jacobians``
returns Drake's order unless asked otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from focus_drake.checks.fields import check_choice
from focus_drake.numba_compile import kernel_array
from focus_drake.rope.robot import JOINT_NAMES, Q_NOMINAL, TOOL_FRAMES, robot_urdf_path

IK_BACKENDS = ("numba", "numpy")


@dataclass(frozen=True)
class IkSettings:
    """Batched damped-least-squares IK settings (metres, radians)."""

    iterations: int = 25
    damping: float = 0.02  # lambda of (J J^T + lambda^2 I); small: near-Newton steps
    rotation_weight: float = 0.3  # metres per radian: balances 5 mm against 2 deg
    max_step: float = 0.4  # largest joint change per iteration (rad); keeps DLS in its basin
    position_tolerance: float = 0.005
    rotation_tolerance: float = np.radians(2.0)
    chunk: int = 4096  # numpy backend: items solved together (bounds memory); numba: unused
    stall_window: int = 4  # iterations over which an item must make progress ...
    stall_ratio: float = 0.8  # ... shrinking its error to below this fraction, or be dropped
    # "numba": the compiled per-item kernel (focus_drake.rope.ik_kernel), the default;
    # "numpy": the batch-vectorised reference it is tested against (same algorithm, same answers
    # to float round-off; faster only for batches of many thousands).
    backend: str = "numba"

    def __post_init__(self):
        check_choice("IkSettings.backend", self.backend, IK_BACKENDS)
        # The compiled kernel indexes its error history by these: no negative values.
        for name in ("iterations", "stall_window"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value >= 0):
                raise ValueError(f"IkSettings.{name} must be a whole number >= 0, got {value!r}")


class RobotKinematics:
    """FK, Jacobians and batched reachability of the dual-arm robot.

    ``RobotKinematics(urdf_path=None)``: the shipped ``models/robot/dual_arm.urdf`` by default.
    """

    def __init__(self, urdf_path: str | None = None, settings: IkSettings | None = None):
        self.urdf_path = str(urdf_path or robot_urdf_path())
        self.model = pin.buildModelFromUrdf(self.urdf_path)
        self.data = self.model.createData()
        self.settings = settings or IkSettings()
        names = tuple(self.model.names[i] for i in range(1, self.model.njoints))
        if names != JOINT_NAMES or self.model.nq != len(JOINT_NAMES):
            raise ValueError(
                f"{self.urdf_path}: joints {names} are not the 16 revolute joints {JOINT_NAMES}"
            )
        self.frame_ids = {}
        for frame in TOOL_FRAMES:
            if not self.model.existFrame(frame):
                raise ValueError(f"{self.urdf_path}: no frame named '{frame}'")
            self.frame_ids[frame] = self.model.getFrameId(frame)
        self.lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(self.model.velocityLimit, dtype=float)
        self.q_nominal = np.array(Q_NOMINAL, dtype=float)
        self._build_chain()
        nominal = self.fk(self.q_nominal)
        self.nominal_poses = nominal
        self.held_rotations = np.stack([nominal[f][:3, :3] for f in TOOL_FRAMES])  # (2,3,3)

    # ---------------------------------------------------------------- Pinocchio, one q
    def fk(self, q) -> dict[str, np.ndarray]:
        """Tool poses {frame name: 4x4 X_WT} at configuration q (16,)."""
        q = self._check_q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return {f: self.data.oMf[i].homogeneous.copy() for f, i in self.frame_ids.items()}

    def tool_jacobians(self, q, convention: str = "drake") -> dict[str, np.ndarray]:
        """Tool Jacobians {frame: (6,16)} of the spatial velocity at the tool origin, in world.

        ``convention="drake"``: rows [w; v]; ``"pinocchio"``: rows [v; w].
        """
        check_choice("convention", convention, ("drake", "pinocchio"))
        q = self._check_q(q)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        out = {}
        for frame, index in self.frame_ids.items():
            J = pin.getFrameJacobian(self.model, self.data, index, pin.LOCAL_WORLD_ALIGNED)
            out[frame] = np.vstack([J[3:], J[:3]]) if convention == "drake" else J.copy()
        return out

    # ---------------------------------------------------------------- numpy, batched
    def _build_chain(self) -> None:
        """Joint placements and axes from Pinocchio's model, for the batched numpy FK."""
        model = self.model
        n = model.nq
        self._parent = np.array([model.parents[j] - 1 for j in range(1, n + 1)])  # -1 = world
        self._R0 = np.stack([model.jointPlacements[j].rotation for j in range(1, n + 1)])
        self._p0 = np.stack([model.jointPlacements[j].translation for j in range(1, n + 1)])
        # The batched FK mixes two columns per joint, which needs joints about a coordinate
        # axis of their frame (RX/RY/RZ in Pinocchio): true of every joint of this URDF.
        axis_index = []
        for j in range(1, n + 1):
            short = model.joints[j].shortname()
            if short not in ("JointModelRX", "JointModelRY", "JointModelRZ"):
                raise ValueError(
                    f"{self.urdf_path}: joint {model.names[j]} is {short}; the batched "
                    "kinematics need revolute joints about +x, +y or +z of their frame"
                )
            axis_index.append("XYZ".index(short[-1]))
        self._axis_index = np.array(axis_index)
        self._R0_identity = np.array([np.array_equal(R0, np.eye(3)) for R0 in self._R0])
        self._tool_joint = []
        self._tool_R = []
        self._tool_p = []
        self._tool_chain = []
        for frame in TOOL_FRAMES:
            f = model.frames[self.frame_ids[frame]]
            joint = f.parentJoint
            self._tool_joint.append(joint - 1)
            self._tool_R.append(np.array(f.placement.rotation))
            self._tool_p.append(np.array(f.placement.translation))
            chain = []
            k = joint - 1
            while k >= 0:
                chain.append(k)
                k = self._parent[k]
            self._tool_chain.append(np.array(sorted(chain)))
        # The same chain as fixed-type contiguous arrays for the compiled kernel (one
        # signature, so numba's on-disk cache is hit every time).
        chains = np.full((2, n), -1, dtype=np.int64)
        for t, chain in enumerate(self._tool_chain):
            chains[t, : len(chain)] = chain
        self._kernel_chain = {
            "parent": self._parent.astype(np.int64),
            "R0": np.ascontiguousarray(self._R0, dtype=float),
            "p0": np.ascontiguousarray(self._p0, dtype=float),
            "axis": self._axis_index.astype(np.int64),
            "R0_identity": self._R0_identity.astype(np.bool_),
            "tool_joint": np.array(self._tool_joint, dtype=np.int64),
            "tool_R": np.ascontiguousarray(np.stack(self._tool_R), dtype=float),
            "tool_p": np.ascontiguousarray(np.stack(self._tool_p), dtype=float),
            "chains": chains,
            "chain_length": np.array([len(c) for c in self._tool_chain], dtype=np.int64),
            "torso": np.intersect1d(*self._tool_chain).astype(np.int64),
        }
        self._kernel_lower = np.ascontiguousarray(self.lower, dtype=float)
        self._kernel_upper = np.ascontiguousarray(self.upper, dtype=float)

    def batch_fk(self, q: np.ndarray, with_jacobian: bool = False):
        """Batched tool kinematics for q (B,16).

        Returns positions (B,2,3), rotations (B,2,3,3) [left, right] and, with
        ``with_jacobian``, Jacobians (B,2,6,16) with rows [v; w] (world-aligned, tool origin).
        """
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.model.nq:
            raise ValueError(f"q must be (B,{self.model.nq}), got {q.shape}")
        pos, rot, jac = self._fk_batch_last(np.ascontiguousarray(q.T), with_jacobian)
        positions = np.moveaxis(pos, -1, 0)
        rotations = np.moveaxis(rot, -1, 0)
        return positions, rotations, (np.moveaxis(jac, -1, 0) if with_jacobian else None)

    def _fk_batch_last(self, qt: np.ndarray, with_jacobian: bool):
        """FK with the batch in the last axis: qt (16,B) -> pos (2,3,B), rot (2,3,3,B),
        jac (2,6,16,B) rows [v; w]. Every operation is on contiguous (B,) rows, so numpy runs
        at memory speed instead of paying per-item overhead on stacked 3x3 products."""
        n, B = qt.shape
        c, s = np.cos(qt), np.sin(qt)
        R = np.empty((n, 3, 3, B))
        p = np.empty((n, 3, B))
        for j in range(n):
            parent = self._parent[j]
            R0, p0 = self._R0[j], self._p0[j]
            Rj, pj = R[j], p[j]
            if parent < 0:
                Rj[:] = R0[:, :, None]
                pj[:] = p0[:, None]
            else:
                Rp, pp = R[parent], p[parent]
                pj[:] = pp
                for k in range(3):
                    if p0[k] != 0.0:
                        pj += Rp[:, k] * p0[k]
                if self._R0_identity[j]:
                    Rj[:] = Rp
                else:
                    np.einsum("ikb,kj->ijb", Rp, R0, out=Rj)
            a = self._axis_index[j]
            # Right-multiplying by a rotation about a coordinate axis mixes two columns.
            b, d = (a + 1) % 3, (a + 2) % 3
            col_b = Rj[:, b].copy()
            col_d = Rj[:, d]
            cj, sj = c[j], s[j]
            Rj[:, b] = cj * col_b + sj * col_d
            Rj[:, d] = cj * col_d - sj * col_b
        pos = np.empty((2, 3, B))
        rot = np.empty((2, 3, 3, B))
        jac = np.zeros((2, 6, n, B)) if with_jacobian else None
        for t in range(2):
            k = self._tool_joint[t]
            np.einsum("ikb,kj->ijb", R[k], self._tool_R[t], out=rot[t])
            pos[t] = p[k]
            for m in range(3):
                if self._tool_p[t][m] != 0.0:
                    pos[t] += R[k][:, m] * self._tool_p[t][m]
            if with_jacobian:
                for j in self._tool_chain[t]:
                    z = R[j][:, self._axis_index[j]]  # joint axis in world (3,B)
                    lever = pos[t] - p[j]
                    jt = jac[t]
                    jt[0, j] = z[1] * lever[2] - z[2] * lever[1]
                    jt[1, j] = z[2] * lever[0] - z[0] * lever[2]
                    jt[2, j] = z[0] * lever[1] - z[1] * lever[0]
                    jt[3:, j] = z
        return pos, rot, jac

    def inverse_kinematics(self, left_positions, right_positions, q_seed=None,
                           rotations=None) -> tuple[np.ndarray, np.ndarray]:
        """Batched IK: joint configurations (B,16) and success flags (B,).

        Targets: tool positions (B,3) each, with the tools' held orientations (``rotations``
        (2,3,3), default: those at ``q_nominal``). Starts from ``q_seed`` ((16,) or (B,16),
        default ``q_nominal``); every iterate is clipped into the joint limits, so a returned
        q is always within limits; success means both tools within ``position_tolerance`` and
        ``rotation_tolerance`` of their targets.
        """
        left = np.atleast_2d(np.asarray(left_positions, dtype=float))
        right = np.atleast_2d(np.asarray(right_positions, dtype=float))
        if left.shape != right.shape or left.shape[1:] != (3,):
            raise ValueError(
                f"left_positions {left.shape} and right_positions {right.shape} must both be (B,3)"
            )
        B = left.shape[0]
        if q_seed is None:
            q_seed = self.q_nominal
        q_seed = np.asarray(q_seed, dtype=float)
        if q_seed.shape == (16,):
            q_seed = np.broadcast_to(q_seed, (B, 16))
        if q_seed.shape != (B, 16):
            raise ValueError(f"q_seed must be (16,) or ({B},16), got {q_seed.shape}")
        R_target = self.held_rotations if rotations is None else np.asarray(rotations, float)
        if R_target.shape != (2, 3, 3):
            raise ValueError(f"rotations must be (2,3,3), got {R_target.shape}")
        targets = np.stack([left, right], axis=1)  # (B,2,3)
        if self.settings.backend == "numba":
            return self._solve_compiled(targets, q_seed, R_target)
        q_out = np.empty((B, 16))
        ok = np.empty(B, dtype=bool)
        for start in range(0, B, self.settings.chunk):
            stop = min(B, start + self.settings.chunk)
            q_out[start:stop], ok[start:stop] = self._solve_chunk(
                targets[start:stop], np.array(q_seed[start:stop]), R_target
            )
        return q_out, ok

    def reachable(self, left_positions, right_positions, q_seed=None) -> np.ndarray:
        """Bool (B,): both tools can reach these positions (B,3) with the held orientations.

        ``q_seed`` as in ``inverse_kinematics``; seeding with the robot's current
        configuration answers "reachable from here" more faithfully than the nominal seed.
        """
        return self.inverse_kinematics(left_positions, right_positions, q_seed)[1]

    def _solve_compiled(self, targets, q_seed, R_target):
        """The compiled kernel over the whole batch (it holds one item at a time, so needs no
        chunks)."""
        from focus_drake.rope import ik_kernel  # numba: imported (and compiled) on first use

        cfg = self.settings
        c = self._kernel_chain
        return ik_kernel.solve_ik(
            # Writeable copies where needed: the default seed is a read-only broadcast, for
            # which numba would compile (and cache) a second version of the kernel.
            kernel_array(targets), kernel_array(q_seed), kernel_array(R_target),
            self._kernel_lower, self._kernel_upper,
            c["parent"], c["R0"], c["p0"], c["axis"], c["R0_identity"], c["tool_joint"],
            c["tool_R"], c["tool_p"], c["chains"], c["chain_length"], c["torso"],
            int(cfg.iterations), float(cfg.damping), float(cfg.rotation_weight),
            float(cfg.max_step), float(cfg.position_tolerance), float(cfg.rotation_tolerance),
            int(cfg.stall_window), float(cfg.stall_ratio),
        )

    def _solve_chunk(self, targets, q, R_target):
        """The numpy reference: the batch vectorised in the last axis, converged or stalled
        items leaving the active set."""
        cfg = self.settings
        qt = np.ascontiguousarray(np.clip(q, self.lower, self.upper).T)  # (16,B)
        tt = np.ascontiguousarray(np.moveaxis(targets, 0, -1))  # (2,3,B)
        lower, upper = self.lower[:, None], self.upper[:, None]
        active = np.arange(q.shape[0])
        ok = np.zeros(q.shape[0], dtype=bool)
        history = np.full((q.shape[0], cfg.stall_window + 1), np.inf)  # recent errors
        lam2 = cfg.damping**2
        w = np.array([1.0] * 3 + [cfg.rotation_weight] * 3)
        for iteration in range(cfg.iterations + 1):
            qa = qt[:, active]
            ta = tt[..., active]
            pos, rot, jac = self._fk_batch_last(qa, with_jacobian=iteration < cfg.iterations)
            err_p = ta - pos  # (2,3,A)
            err_w = _rotation_error_batch_last(R_target, rot)  # (2,3,A)
            done = (np.sqrt((err_p**2).sum(axis=1)).max(axis=0) < cfg.position_tolerance) & (
                np.sqrt((err_w**2).sum(axis=1)).max(axis=0) < cfg.rotation_tolerance
            )
            ok[active[done]] = True
            # Give up on items whose scaled error has not fallen by stall_ratio over the last
            # stall_window iterations: they sit on a joint limit or outside the workspace.
            # (Converging DLS shrinks the error by far more than that per window.)
            scaled = np.maximum(
                np.sqrt((err_p**2).sum(axis=1)).max(axis=0) / cfg.position_tolerance,
                np.sqrt((err_w**2).sum(axis=1)).max(axis=0) / cfg.rotation_tolerance,
            )
            history[active] = np.roll(history[active], -1, axis=1)
            history[active, -1] = scaled
            stalled = scaled > cfg.stall_ratio * history[active, 0]
            keep = ~done & ~stalled
            active = active[keep]
            if active.size == 0 or iteration == cfg.iterations:
                break
            err = (np.concatenate([err_p[..., keep], err_w[..., keep]], axis=1)
                   * w[None, :, None]).reshape(12, -1)
            J = (jac[..., keep] * w[None, :, None, None]).reshape(12, 16, -1)
            JJt = self._jjt(J)
            JJt[np.arange(12), np.arange(12)] += lam2
            dq = np.einsum("ijb,ib->jb", J, _batched_spd_solve_batch_last(JJt, err))
            scale = np.minimum(1.0, cfg.max_step / np.maximum(np.abs(dq).max(axis=0), 1e-12))
            qt[:, active] = np.clip(qa[:, keep] + dq * scale, lower, upper)
        return qt.T, ok

    def _jjt(self, J: np.ndarray) -> np.ndarray:
        """J J^T (12,12,B) using the block structure: each tool's rows only touch the torso
        and its own arm's columns, and the two tools only share the torso columns."""
        left, right = self._tool_chain
        torso = np.intersect1d(left, right)
        JL, JR = J[:6][:, left], J[6:][:, right]
        out = np.empty((12, 12, J.shape[-1]))
        out[:6, :6] = np.einsum("ijb,kjb->ikb", JL, JL)
        out[6:, 6:] = np.einsum("ijb,kjb->ikb", JR, JR)
        out[:6, 6:] = np.einsum("ijb,kjb->ikb", J[:6][:, torso], J[6:][:, torso])
        out[6:, :6] = np.swapaxes(out[:6, 6:], 0, 1)
        return out

    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.model.nq,):
            raise ValueError(f"q must have {self.model.nq} entries, got {q.shape}")
        return q


def _batched_spd_solve_batch_last(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solves A x = b for symmetric positive-definite A (n,n,B), b (n,B) by Cholesky.

    Vectorised over the batch (the last, contiguous axis) with Python loops only over the
    small matrix size: for thousands of 12x12 systems this beats np.linalg.solve, which pays
    a LAPACK call per matrix.
    """
    n = A.shape[0]
    L = np.zeros_like(A)
    for j in range(n):
        Lj = L[j, :j]
        d = A[j, j] - np.einsum("kb,kb->b", Lj, Lj)
        L[j, j] = np.sqrt(np.maximum(d, 1e-300))
        if j + 1 < n:
            L[j + 1 :, j] = (A[j + 1 :, j] - np.einsum("ikb,kb->ib", L[j + 1 :, :j], Lj)) / L[j, j]
    y = np.empty_like(b)
    for i in range(n):
        y[i] = (b[i] - np.einsum("kb,kb->b", L[i, :i], y[:i])) / L[i, i]
    x = np.empty_like(b)
    for i in range(n - 1, -1, -1):
        x[i] = (y[i] - np.einsum("kb,kb->b", L[i + 1 :, i], x[i + 1 :])) / L[i, i]
    return x


def _rotation_error_batch_last(R_target: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """World-frame rotation vectors (2,3,B) taking rot (2,3,3,B) to R_target (2,3,3)."""
    R_err = np.einsum("tim,tkmb->tikb", R_target, rot)  # R_target @ rot^T
    return np.moveaxis(_rotation_vector(np.moveaxis(R_err, -1, 0)), 0, -1)


def _rotation_vector(R: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (...,3) of rotations (...,3,3) (angle in [0, pi))."""
    vee = 0.5 * np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    sin = np.linalg.norm(vee, axis=-1)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arctan2(sin, cos)
    # Near angle pi the axis from vee is ill-conditioned, but then the target is hopeless for
    # a few DLS steps anyway; the gain angle/sin keeps small errors exact.
    gain = np.where(sin > 1e-9, angle / np.maximum(sin, 1e-12), 1.0)
    return vee * gain[..., None]


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle (rad) between rotations (...,3,3)."""
    R = np.swapaxes(R_a, -1, -2) @ R_b
    return np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0))


def warm_compiled() -> None:
    """Compile (or load from numba's cache) :func:`focus_drake.rope.ik_kernel.solve_ik` by one
    IK solve with the default settings (see :func:`focus_drake.numba_compile.warm_kernels`)."""
    kinematics = RobotKinematics()
    left, right = (kinematics.nominal_poses[f][:3, 3][None] for f in TOOL_FRAMES)
    kinematics.reachable(left, right)
