"""Compiled (numba) batched damped-least-squares IK of the dual-arm robot (no Drake, no Pinocchio).

The same algorithm as the numpy reference ``RobotKinematics._solve_chunk`` in
:mod:`focus_drake.rope.kinematics`, item by item instead of vectorised over the batch: the
planner asks about 16-60 targets at a time, where the numpy path is dominated by the overhead of
its hundreds of small array operations per iteration, while this loop costs a few microseconds
per item and iteration and lets every item stop as soon as it converges or stalls.

Per item and iteration, as the reference:

* forward kinematics along the joint chain (joint placements ``R0``/``p0`` and coordinate axes
  read from the URDF by ``RobotKinematics._build_chain``), the tool poses and the Jacobian rows
  [v; w] of both tools (world-aligned, at the tool origin);
* the error: target minus tool position, and the rotation vector taking the tool's rotation to
  the held one; success when both tools are within the position and the rotation tolerance;
* the stall rule: the scaled error max(|e_p| / position_tolerance, |e_w| / rotation_tolerance)
  must fall below ``stall_ratio`` times its value ``stall_window`` iterations earlier;
* otherwise a damped step dq = J^T (J J^T + lambda^2 I)^-1 e on the rows weighted by
  [1, 1, 1, rotation_weight x 3] (J J^T by blocks: the tools share only the torso columns;
  Cholesky with the same pivot floor), scaled down to at most ``max_step`` per joint and
  clipped into the joint limits.

The arithmetic follows the reference term by term (the same sums in the same order, the same
floors, NaN propagating as numpy's ``maximum``/``clip`` do), so the two agree to float round-off
(``tests/rope/test_ik_kernel.py``). Compiled on first use and cached next to this file (numba's
``cache=True``); where no cache directory is writable it compiles in memory instead.
"""

from __future__ import annotations

import math

import numpy as np

from focus_drake.numba_compile import compiled


_compiled = compiled(__name__)


@_compiled
def _nan_max(a, b):
    # numpy's maximum: NaN if either is NaN.
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@_compiled
def _nan_min(a, b):
    if a != a or b != b:
        return math.nan
    return a if a <= b else b


@_compiled
def _clip(x, lo, hi):
    # np.clip(x, lo, hi) == minimum(maximum(x, lo), hi), NaN propagating.
    return _nan_min(_nan_max(x, lo), hi)


@_compiled
def _forward_kinematics(q, parent, R0, p0, axis, R0_identity, tool_joint, tool_R, tool_p,
                        chains, chain_length, with_jacobian, R, p, pos, rot, jac):
    """Joint frames R (n,3,3), p (n,3); tool positions pos (2,3), rotations rot (2,3,3) and,
    with_jacobian, Jacobians jac (2,6,n) rows [v; w]; all written in place."""
    n = q.shape[0]
    for j in range(n):
        c = math.cos(q[j])
        s = math.sin(q[j])
        par = parent[j]
        if par < 0:
            for i in range(3):
                p[j, i] = p0[j, i]
                for k in range(3):
                    R[j, i, k] = R0[j, i, k]
        else:
            for i in range(3):
                p[j, i] = p[par, i]
            for k in range(3):
                if p0[j, k] != 0.0:
                    for i in range(3):
                        p[j, i] += R[par, i, k] * p0[j, k]
            if R0_identity[j]:
                for i in range(3):
                    for k in range(3):
                        R[j, i, k] = R[par, i, k]
            else:
                for i in range(3):
                    for m in range(3):
                        acc = 0.0
                        for k in range(3):
                            acc += R[par, i, k] * R0[j, k, m]
                        R[j, i, m] = acc
        # Right-multiplying by a rotation about a coordinate axis mixes two columns.
        a = axis[j]
        b = (a + 1) % 3
        d = (a + 2) % 3
        for i in range(3):
            col_b = R[j, i, b]
            col_d = R[j, i, d]
            R[j, i, b] = c * col_b + s * col_d
            R[j, i, d] = c * col_d - s * col_b
    for t in range(2):
        k = tool_joint[t]
        for i in range(3):
            for m in range(3):
                acc = 0.0
                for l in range(3):
                    acc += R[k, i, l] * tool_R[t, l, m]
                rot[t, i, m] = acc
            pos[t, i] = p[k, i]
        for m in range(3):
            if tool_p[t, m] != 0.0:
                for i in range(3):
                    pos[t, i] += R[k, i, m] * tool_p[t, m]
        if with_jacobian:
            for r in range(6):
                for j in range(n):
                    jac[t, r, j] = 0.0
            for c_index in range(chain_length[t]):
                j = chains[t, c_index]
                a = axis[j]
                z0 = R[j, 0, a]
                z1 = R[j, 1, a]
                z2 = R[j, 2, a]
                l0 = pos[t, 0] - p[j, 0]
                l1 = pos[t, 1] - p[j, 1]
                l2 = pos[t, 2] - p[j, 2]
                jac[t, 0, j] = z1 * l2 - z2 * l1
                jac[t, 1, j] = z2 * l0 - z0 * l2
                jac[t, 2, j] = z0 * l1 - z1 * l0
                jac[t, 3, j] = z0
                jac[t, 4, j] = z1
                jac[t, 5, j] = z2


@_compiled
def _product_transposed(R_target, rot, t, i, k):
    # (R_target @ rot^T)[i, k] of tool t
    acc = 0.0
    for m in range(3):
        acc += R_target[t, i, m] * rot[t, k, m]
    return acc


@_compiled
def _rotation_error(R_target, rot, out):
    """World-frame rotation vectors out (2,3) taking rot (2,3,3) to R_target (2,3,3)."""
    for t in range(2):
        v0 = 0.5 * (_product_transposed(R_target, rot, t, 2, 1)
                    - _product_transposed(R_target, rot, t, 1, 2))
        v1 = 0.5 * (_product_transposed(R_target, rot, t, 0, 2)
                    - _product_transposed(R_target, rot, t, 2, 0))
        v2 = 0.5 * (_product_transposed(R_target, rot, t, 1, 0)
                    - _product_transposed(R_target, rot, t, 0, 1))
        trace = (_product_transposed(R_target, rot, t, 0, 0)
                 + _product_transposed(R_target, rot, t, 1, 1)
                 + _product_transposed(R_target, rot, t, 2, 2))
        sin = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        cos = _clip((trace - 1.0) * 0.5, -1.0, 1.0)
        angle = math.atan2(sin, cos)
        # Near angle pi the axis from vee is ill-conditioned (as in the reference).
        gain = angle / _nan_max(sin, 1e-12) if sin > 1e-9 else 1.0
        out[t, 0] = v0 * gain
        out[t, 1] = v1 * gain
        out[t, 2] = v2 * gain


@_compiled
def _spd_solve(A, b, L, y, x):
    """x = A^-1 b for symmetric positive-definite A (n,n) by Cholesky (pivots floored at 1e-300)."""
    n = A.shape[0]
    for j in range(n):
        d = 0.0
        for k in range(j):
            d += L[j, k] * L[j, k]
        L[j, j] = math.sqrt(_nan_max(A[j, j] - d, 1e-300))
        for i in range(j + 1, n):
            acc = 0.0
            for k in range(j):
                acc += L[i, k] * L[j, k]
            L[i, j] = (A[i, j] - acc) / L[j, j]
    for i in range(n):
        acc = 0.0
        for k in range(i):
            acc += L[i, k] * y[k]
        y[i] = (b[i] - acc) / L[i, i]
    for i in range(n - 1, -1, -1):
        acc = 0.0
        for k in range(i + 1, n):
            acc += L[k, i] * x[k]
        x[i] = (y[i] - acc) / L[i, i]


@_compiled
def solve_ik(targets, seeds, R_target, lower, upper, parent, R0, p0, axis, R0_identity,
             tool_joint, tool_R, tool_p, chains, chain_length, torso, iterations, damping,
             rotation_weight, max_step, position_tolerance, rotation_tolerance, stall_window,
             stall_ratio):
    """Batched IK: q (B,n) and success flags (B,) for tool targets (B,2,3) from seeds (B,n).

    The chain arrays are those of ``RobotKinematics._build_chain`` (``chains`` (2,n) padded,
    the first ``chain_length[t]`` entries used, ascending; ``torso`` the joints in both chains);
    the scalars those of ``IkSettings``.
    """
    B = targets.shape[0]
    n = seeds.shape[1]
    q_out = np.empty((B, n))
    ok = np.zeros(B, dtype=np.bool_)
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    pos = np.empty((2, 3))
    rot = np.empty((2, 3, 3))
    jac = np.zeros((2, 6, n))
    err_w = np.empty((2, 3))
    J = np.zeros((12, n))
    e = np.empty(12)
    A = np.empty((12, 12))
    L = np.zeros((12, 12))
    y = np.empty(12)
    x = np.empty(12)
    dq = np.empty(n)
    history = np.empty(stall_window + 1)
    q = np.empty(n)
    lam2 = damping * damping
    weight = np.array([1.0, 1.0, 1.0, rotation_weight, rotation_weight, rotation_weight])
    for item in range(B):
        for j in range(n):
            q[j] = _clip(seeds[item, j], lower[j], upper[j])
        history[:] = np.inf
        for iteration in range(iterations + 1):
            with_jacobian = iteration < iterations
            _forward_kinematics(q, parent, R0, p0, axis, R0_identity, tool_joint, tool_R,
                                tool_p, chains, chain_length, with_jacobian, R, p, pos, rot, jac)
            _rotation_error(R_target, rot, err_w)
            position_error = math.nan
            rotation_error = math.nan
            for t in range(2):
                e0 = targets[item, t, 0] - pos[t, 0]
                e1 = targets[item, t, 1] - pos[t, 1]
                e2 = targets[item, t, 2] - pos[t, 2]
                ep = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                ew = math.sqrt(err_w[t, 0] * err_w[t, 0] + err_w[t, 1] * err_w[t, 1]
                               + err_w[t, 2] * err_w[t, 2])
                position_error = ep if t == 0 else _nan_max(position_error, ep)
                rotation_error = ew if t == 0 else _nan_max(rotation_error, ew)
                e[6 * t] = e0
                e[6 * t + 1] = e1
                e[6 * t + 2] = e2
                e[6 * t + 3] = err_w[t, 0]
                e[6 * t + 4] = err_w[t, 1]
                e[6 * t + 5] = err_w[t, 2]
            done = position_error < position_tolerance and rotation_error < rotation_tolerance
            if done:
                ok[item] = True
            scaled = _nan_max(position_error / position_tolerance,
                              rotation_error / rotation_tolerance)
            for k in range(stall_window):
                history[k] = history[k + 1]
            history[stall_window] = scaled
            stalled = scaled > stall_ratio * history[0]
            if done or stalled or iteration == iterations:
                break
            for t in range(2):
                for i in range(6):
                    r = 6 * t + i
                    e[r] = e[r] * weight[i]
                    for j in range(n):
                        J[r, j] = jac[t, i, j] * weight[i]
            # J J^T by blocks: each tool's rows only touch its chain's columns, and the two
            # tools share only the torso's.
            for t in range(2):
                o = 6 * t
                for i in range(6):
                    for k in range(6):
                        acc = 0.0
                        for c_index in range(chain_length[t]):
                            j = chains[t, c_index]
                            acc += J[o + i, j] * J[o + k, j]
                        A[o + i, o + k] = acc
            for i in range(6):
                for k in range(6):
                    acc = 0.0
                    for c_index in range(torso.shape[0]):
                        j = torso[c_index]
                        acc += J[i, j] * J[6 + k, j]
                    A[i, 6 + k] = acc
                    A[6 + k, i] = acc
            for i in range(12):
                A[i, i] += lam2
            _spd_solve(A, e, L, y, x)
            largest = 0.0
            for j in range(n):
                acc = 0.0
                for i in range(12):
                    acc += J[i, j] * x[i]
                dq[j] = acc
                largest = _nan_max(largest, abs(acc))
            scale = _nan_min(1.0, max_step / _nan_max(largest, 1e-12))
            for j in range(n):
                q[j] = _clip(q[j] + dq[j] * scale, lower[j], upper[j])
        for j in range(n):
            q_out[item, j] = q[j]
    return q_out, ok
