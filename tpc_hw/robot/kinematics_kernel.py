"""Compiled (numba) forward kinematics of a serial chain of revolute joints (an iCub arm).

Why by hand: the touch mapping M needs ``f(q + thetadot dt)`` on every touching cycle of the
1 kHz loop, at a joint vector no pinocchio pass of the cycle has seen. Through pinocchio's
Python binding that is ~5 calls (``forwardKinematics``, ``updateFramePlacement``, two copies,
``SE3ToXYZQUAT`` and an index) costing ~20 us of interpreter glue for ~200 flops of C++;
inside one compiled kernel (:func:`chain_pose`, called by the touch mapping's kernel) it is
well under a microsecond. pinocchio stays the source of the model: :meth:`ArmModel.chain
<tpc_hw.robot.kinematics.ArmModel.chain>` packs its reduced model's joint placements, axes
and the end-effector frame's placement, and the arithmetic follows pinocchio's order
(``liMi = jointPlacement * R(axis, q)``, ``oMi = oMi_parent * liMi``, ``oMf = oMi * placement``;
the axis-angle rotation as Eigen's ``AngleAxis::toRotationMatrix``; the quaternion as Eigen's
``Quaternion(Matrix3)``, then ``qw >= 0`` as ``kinematics.pose_from_placement``), so the pose
equals :meth:`ArmModel.fk <tpc_hw.robot.kinematics.ArmModel.fk>` to rounding
(``tests/control/test_touch_kernel.py`` asserts 1e-12; with the pinned pinocchio wheel the
two agree bit for bit on 20000 random joint vectors per arm, measured).

The packed chain (``float64``, shape ``(n + 2, 6, 3)``): entry ``i < n`` is joint ``i``'s
placement in its parent joint's frame, rows 0-2 the rotation (row-major), row 3 the
translation (m), row 4 the unit joint axis (in the joint frame), row 5 ``[kind, 0, 0]`` with
kind 0 for an unaligned axis and 1, 2, 3 for pinocchio's RX, RY, RZ; entry ``n`` the placement
of the hand frame (e.g. ``r_hand_dh_frame``) in the last joint's frame; entry ``n + 1`` the
wrist frame's (``r_forearm_dh_frame``) in its joint's frame, row 5 ``[index of that joint, 0,
0]``. Joints in chain order (joint ``i``'s parent is joint ``i - 1``, joint 0's the root).
:func:`chain_pass` is the loop's kinematics pass (hand placement, Jacobian, wrist rotation:
``ArmModel.fk_jacobian``), bit for bit pinocchio's too (same operations, same order).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def _forward(chain: np.ndarray, q: np.ndarray, Rs: np.ndarray, ts: np.ndarray) -> None:
    """Every joint's placement ``oMi`` at ``q``: rotations ``Rs`` (n, 3, 3), positions ``ts``
    (n, 3) m, root frame (pinocchio's ``forwardKinematics``)."""
    n = chain.shape[0] - 2
    Rl = np.empty((3, 3))
    Rj = np.empty((3, 3))
    for i in range(n):
        ax, ay, az = chain[i, 4, 0], chain[i, 4, 1], chain[i, 4, 2]
        c = math.cos(q[i])
        s = math.sin(q[i])
        # Eigen's AngleAxis::toRotationMatrix
        sx, sy, sz = s * ax, s * ay, s * az
        cx, cy, cz = (1.0 - c) * ax, (1.0 - c) * ay, (1.0 - c) * az
        tmp = cx * ay
        Rj[0, 1] = tmp - sz
        Rj[1, 0] = tmp + sz
        tmp = cx * az
        Rj[0, 2] = tmp + sy
        Rj[2, 0] = tmp - sy
        tmp = cy * az
        Rj[1, 2] = tmp - sx
        Rj[2, 1] = tmp + sx
        Rj[0, 0] = cx * ax + c
        Rj[1, 1] = cy * ay + c
        Rj[2, 2] = cz * az + c
        kind = int(chain[i, 5, 0])
        if kind:  # RX, RY, RZ: the axis's own entry is exactly 1, as pinocchio's
            Rj[kind - 1, kind - 1] = 1.0
        # liMi = jointPlacement * (Rj, 0): rotation R0 Rj, translation R0 0 + t0 = t0
        if i == 0:
            _matmul(chain[i, :3], Rj, Rs[0])
            for a in range(3):
                ts[0, a] = chain[i, 3, a]
            continue
        _matmul(chain[i, :3], Rj, Rl)
        # oMi = oMi_parent * liMi
        _compose(Rs[i - 1], ts[i - 1], Rl, chain[i, 3], Rs[i], ts[i])


@njit(cache=True, fastmath=False)
def chain_placement(chain: np.ndarray, q: np.ndarray, p: np.ndarray, R: np.ndarray) -> None:
    """Placement of the chain's hand frame at joints ``q`` (n,) rad: position ``p`` (3,) m
    and rotation ``R`` (3, 3) in the root frame (written in place)."""
    n = chain.shape[0] - 2
    Rs = np.empty((n, 3, 3))
    ts = np.empty((n, 3))
    _forward(chain, q, Rs, ts)
    # oMf = oMi * frame placement
    _compose(Rs[n - 1], ts[n - 1], chain[n, :3], chain[n, 3], R, p)


@njit(cache=True, fastmath=False)
def chain_pass(chain: np.ndarray, q: np.ndarray, p: np.ndarray, R: np.ndarray, J: np.ndarray,
               R_w: np.ndarray) -> None:
    """One kinematics pass at ``q``: the hand frame's position ``p`` (3,) m and rotation ``R``
    (3, 3), its Jacobian ``J`` (6, 7) (linear then angular, root axes: pinocchio's
    ``computeFrameJacobian`` in ``LOCAL_WORLD_ALIGNED``, column ``i`` = ``[w_i x (p - t_i),
    w_i]`` with ``w_i`` joint i's axis in the root frame) and the wrist frame's rotation
    ``R_w`` (3, 3) (``ArmModel.fk_jacobian``)."""
    n = chain.shape[0] - 2
    Rs = np.empty((n, 3, 3))
    ts = np.empty((n, 3))
    _forward(chain, q, Rs, ts)
    _compose(Rs[n - 1], ts[n - 1], chain[n, :3], chain[n, 3], R, p)
    w = np.empty(3)
    d = np.empty(3)
    for i in range(n):
        kind = int(chain[i, 5, 0])
        Ri = Rs[i]
        if kind:  # an aligned axis: a column of the joint's rotation
            for a in range(3):
                w[a] = Ri[a, kind - 1]
        else:
            ax, ay, az = chain[i, 4, 0], chain[i, 4, 1], chain[i, 4, 2]
            for a in range(3):
                w[a] = _dot3(Ri[a, 0] * ax, Ri[a, 1] * ay, Ri[a, 2] * az, a)
        for a in range(3):
            d[a] = p[a] - ts[i, a]
        J[0, i] = w[1] * d[2] - w[2] * d[1]
        J[1, i] = w[2] * d[0] - w[0] * d[2]
        J[2, i] = w[0] * d[1] - w[1] * d[0]
        J[3, i] = w[0]
        J[4, i] = w[1]
        J[5, i] = w[2]
    k = int(chain[n + 1, 5, 0])
    t_w = np.empty(3)
    _compose(Rs[k], ts[k], chain[n + 1, :3], chain[n + 1, 3], R_w, t_w)


@njit(cache=True, fastmath=False)
def _compose(R1: np.ndarray, t1: np.ndarray, R2: np.ndarray, t2: np.ndarray, R: np.ndarray,
             t: np.ndarray) -> None:
    """``(R, t) = (R1, t1) * (R2, t2)``: ``R = R1 R2``, ``t = R1 t2 + t1``."""
    _matmul(R1, R2, R)
    for a in range(3):
        t[a] = _dot3(R1[a, 0] * t2[0], R1[a, 1] * t2[1], R1[a, 2] * t2[2], a) + t1[a]


@njit(cache=True, fastmath=False)
def _dot3(x0: float, x1: float, x2: float, row: int) -> float:
    """The sum of a row's three products in Eigen's order for a 3x3 product (SSE2 build):
    rows 0 and 1 run in one packet, left to right; row 2 is a scalar reduction,
    ``x0 + (x1 + x2)``."""
    if row < 2:
        return (x0 + x1) + x2
    return x0 + (x1 + x2)


@njit(cache=True, fastmath=False)
def _matmul(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
    """``C = A B`` (3, 3), each entry summed as :func:`_dot3`."""
    for a in range(3):
        for b in range(3):
            C[a, b] = _dot3(A[a, 0] * B[0, b], A[a, 1] * B[1, b], A[a, 2] * B[2, b], a)


@njit(cache=True, fastmath=False)
def placement_pose(p: np.ndarray, R: np.ndarray, out: np.ndarray) -> None:
    """``out`` (7,) = ``[p, qw, qx, qy, qz]`` with ``qw >= 0``: the quaternion of ``R`` as
    Eigen's ``Quaternion(Matrix3)`` computes it (``kinematics.pose_from_placement``)."""
    out[0], out[1], out[2] = p[0], p[1], p[2]
    t = R[0, 0] + (R[1, 1] + R[2, 2])  # Eigen's trace: a scalar reduction of 3
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        w = 0.5 * t
        t = 0.5 / t
        x = (R[2, 1] - R[1, 2]) * t
        y = (R[0, 2] - R[2, 0]) * t
        z = (R[1, 0] - R[0, 1]) * t
    else:
        i = 0
        if R[1, 1] > R[0, 0]:
            i = 1
        if R[2, 2] > R[i, i]:
            i = 2
        j = (i + 1) % 3
        k = (j + 1) % 3
        t = math.sqrt(R[i, i] - R[j, j] - R[k, k] + 1.0)
        v = np.empty(3)
        v[i] = 0.5 * t
        t = 0.5 / t
        w = (R[k, j] - R[j, k]) * t
        v[j] = (R[j, i] + R[i, j]) * t
        v[k] = (R[k, i] + R[i, k]) * t
        x, y, z = v[0], v[1], v[2]
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    out[3], out[4], out[5], out[6] = w, x, y, z


@njit(cache=True, fastmath=False)
def chain_pose(chain: np.ndarray, q: np.ndarray, out: np.ndarray) -> None:
    """``out`` (7,): the pose ``[x, y, z, qw, qx, qy, qz]`` of the chain's frame at ``q``
    (``ArmModel.fk``)."""
    p = np.empty(3)
    R = np.empty((3, 3))
    chain_placement(chain, q, p, R)
    placement_pose(p, R, out)


@njit(cache=True, fastmath=False)
def hand_pose_kernel(p: np.ndarray, R: np.ndarray, out: np.ndarray) -> None:
    """``out`` (7,) = ``[p, quat(R)]``, the unit quaternion wxyz of ``R`` by Shepperd's method
    (``tpc_hw.control.poses.quat_from_matrix``, same branches and operations): the control
    loop's measured pose (not ``qw >= 0``: it is put in the GMR mean's hemisphere after)."""
    m00, m01, m02 = R[0, 0], R[0, 1], R[0, 2]
    m10, m11, m12 = R[1, 0], R[1, 1], R[1, 2]
    m20, m21, m22 = R[2, 0], R[2, 1], R[2, 2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    out[0] = p[0]
    out[1] = p[1]
    out[2] = p[2]
    out[3] = w / n
    out[4] = x / n
    out[5] = y / n
    out[6] = z / n


@njit(cache=True, fastmath=False)
def chain_pass_pose(chain: np.ndarray, q: np.ndarray, p: np.ndarray, R: np.ndarray,
                    J: np.ndarray, R_w: np.ndarray, pose: np.ndarray) -> None:
    """The control cycle's kinematics in one call: :func:`chain_pass` and the measured hand
    pose (7,) of :func:`hand_pose_kernel`, all written in place."""
    chain_pass(chain, q, p, R, J, R_w)
    hand_pose_kernel(p, R, pose)
