"""Compiled (numba) kernel of the touch mapping M's arithmetic (``TouchpadCorrection``).

In a cycle where the teacher touches a pad, :meth:`TouchpadCorrection.joint_increment` builds the
wrist twist from the slides (the seed matrix of 002 Sec 2.3), rotates it to the root frame and
solves the damped least squares on the first 5 Jacobian columns, then sets the two hand joints:
~25 small numpy calls that make the correcting cycles the slowest of the loop (its p99).
:func:`joint_increment_kernel` does the same arithmetic in one compiled call; the reference
(``TouchpadCorrection.use_kernel = False``) is kept and compared in
``tests/control/test_kernels.py``. ``np.linalg.solve`` here is LAPACK's ``gesv`` as in numpy,
so the two agree to rounding. :func:`touch_increment_kernel` is the increment's last step
(normalise, two hemisphere alignments, a difference) in one call, same operations.
:func:`touch_correction_kernel` is a whole touching call in one compiled call: the joint
increment, ``f(q + thetadot dt)`` by the compiled chain of
:mod:`tpc_hw.robot.kinematics_kernel` (pinocchio's arithmetic, the same pose as
``ArmModel.fk``), the pass at ``q`` (the loop's own numbers, recomputed in ~1 us rather than
passed in: fewer arguments to unbox) and the increment: one call of 9 arguments instead of ~10
Python and pinocchio calls on the loop's slowest cycles.

Units: ``du``, ``dv`` px (5,); ``k_v`` m/px, ``k_w`` and ``k_h`` rad/px; ``R`` (3, 3) wrist
rotation in the root frame; ``J`` (6, 7) hand Jacobian (root axes); result ``dq`` (7,) rad.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tpc_hw.robot.kinematics_kernel import chain_pass, chain_pose, placement_pose


@njit(cache=True, fastmath=False)
def gemm_nt(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """``out = A B^T`` summed in column order (``out[i, k] = sum_m A[i, m] B[k, m]``)."""
    for i in range(A.shape[0]):
        for k in range(B.shape[0]):
            acc = 0.0
            for m in range(A.shape[1]):
                acc += A[i, m] * B[k, m]
            out[i, k] = acc


@njit(cache=True, fastmath=False)
def joint_increment_kernel(
    du: np.ndarray,
    dv: np.ndarray,
    k_v: float,
    k_w: float,
    k_h: float,
    R: np.ndarray,
    J: np.ndarray,
    damping: float,
    dq: np.ndarray,
) -> None:
    """Writes ``thetadot dt`` (7,) into ``dq`` (see ``TouchpadCorrection.joint_increment``)."""
    tw = np.empty(6)
    tw[0] = k_v * (-dv[0] + dv[2])
    tw[1] = k_v * (dv[1] - dv[3])
    tw[2] = k_v * (-du[0] - du[1] - du[2] - du[3])
    tw[3] = k_w * (-du[0] + du[2])
    tw[4] = k_w * (du[1] - du[3])
    tw[5] = k_w * (dv[0] + dv[1] + dv[2] + dv[3])
    x = np.empty(6)
    nonzero = False
    for h in range(2):
        for i in range(3):
            acc = 0.0
            for k in range(3):
                acc += R[i, k] * tw[3 * h + k]
            x[3 * h + i] = acc
            if acc != 0.0:
                nonzero = True
    for j in range(7):
        dq[j] = 0.0
    if nonzero:
        A = np.empty((6, 6))
        gemm_nt(J[:, :5], J[:, :5], A)
        for i in range(6):
            A[i, i] += damping * damping
        y = np.linalg.solve(A, x)
        for j in range(5):
            acc = 0.0
            for i in range(6):
                acc += J[i, j] * y[i]
            dq[j] = acc
    dq[5] = k_h * du[4]
    dq[6] = k_h * dv[4]


@njit(cache=True, fastmath=False)
def touch_increment_kernel(
    moved: np.ndarray, here: np.ndarray, target: np.ndarray, relative: bool, out: np.ndarray
) -> None:
    """``delta_eps`` (7,) into ``out``, as the end of ``TouchpadCorrection.correction``:
    ``moved`` = f(q + thetadot dt) normalised, ``ref`` = ``here`` = f(q) in ``target``'s
    hemisphere (``relative``) or ``target``; ``out = align(moved, ref) - ref``."""
    w, a, b, c = moved[3], moved[4], moved[5], moved[6]
    n = math.sqrt(w * w + a * a + b * b + c * c)
    m = np.empty(7)
    m[0], m[1], m[2] = moved[0], moved[1], moved[2]
    if n < 1e-12:
        m[3], m[4], m[5], m[6] = 1.0, 0.0, 0.0, 0.0
    else:
        m[3], m[4], m[5], m[6] = w / n, a / n, b / n, c / n
    ref = np.empty(7)
    for i in range(7):
        ref[i] = here[i] if relative else target[i]
    if relative and (ref[3] * target[3] + ref[4] * target[4] + ref[5] * target[5]
                     + ref[6] * target[6]) < 0.0:
        for i in range(3, 7):
            ref[i] = -ref[i]
    if m[3] * ref[3] + m[4] * ref[4] + m[5] * ref[5] + m[6] * ref[6] < 0.0:
        for i in range(3, 7):
            m[i] = -m[i]
    for i in range(7):
        out[i] = m[i] - ref[i]


@njit(cache=True, fastmath=False)
def touch_correction_kernel(
    q: np.ndarray,
    du: np.ndarray,
    dv: np.ndarray,
    gains: np.ndarray,
    target: np.ndarray,
    relative: bool,
    chain: np.ndarray,
    dq: np.ndarray,
    out: np.ndarray,
) -> None:
    """One touching call of ``TouchpadCorrection.correction``: ``thetadot dt`` into ``dq``
    (7,) rad and ``delta_eps`` into ``out`` (7,). ``gains`` (4,): ``k_v``, ``k_w``, ``k_h``,
    ``damping``; ``chain``: the hand's packed chain (``ArmModel.chain``), whose pass at ``q``
    gives the hand placement, the wrist rotation and the Jacobian (the numbers of the loop's
    pass at ``q``: same function); ``target`` (7,) the current target pose."""
    p = np.empty(3)
    R = np.empty((3, 3))
    J = np.zeros((6, 7))
    R_w = np.empty((3, 3))
    chain_pass(chain, q, p, R, J, R_w)
    joint_increment_kernel(du, dv, gains[0], gains[1], gains[2], R_w, J, gains[3], dq)
    qm = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        qm[i] = q[i] + dq[i]
    moved = np.empty(7)
    chain_pose(chain, qm, moved)
    here = np.empty(7)
    placement_pose(p, R, here)
    touch_increment_kernel(moved, here, target, relative, out)


def check_touch_kernel() -> bool:
    """Make sure the cached :func:`touch_correction_kernel` runs today's kinematics kernels.

    numba's cache (``cache=True``) checks only the source file of the cached function, so a
    cached :func:`touch_correction_kernel` may still hold an old copy of the functions of
    :mod:`tpc_hw.robot.kinematics_kernel` that it calls (after that file changed). This runs
    it once on a fixed two-joint chain against the step kernels (each cached from its own
    file) and recompiles it if they differ; RuntimeError if they still do. Returns whether it
    recompiled. Called by ``mapping.warm_kernel`` (outside any control cycle).
    """
    rng = np.random.default_rng(15)
    chain = np.zeros((4, 6, 3))  # two joints, the hand frame, the wrist frame (on joint 0)
    for i in range(4):
        chain[i, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        chain[i, 3] = rng.normal(size=3) * 0.1
    axis = rng.normal(size=3)
    chain[0, 4] = axis / np.linalg.norm(axis)
    chain[1, 4, 1] = 1.0
    chain[1, 5, 0] = 2.0  # an RY joint
    q = np.array([0.3, -0.7])
    du = np.array([1.0, -2.0, 3.0, 0.0, 4.0])
    dv = np.array([0.0, 2.0, -1.0, 5.0, -3.0])
    gains = np.array([1e-3, 1e-2, 1e-2, 0.01])
    target = np.array([0.1, 0.2, 0.3, 0.5, -0.5, 0.5, -0.5])
    p, R, J, R_w = np.empty(3), np.empty((3, 3)), np.zeros((6, 7)), np.empty((3, 3))
    chain_pass(chain, q, p, R, J, R_w)
    want_dq = np.empty(7)
    joint_increment_kernel(du, dv, gains[0], gains[1], gains[2], R_w, J, gains[3], want_dq)
    moved = np.empty(7)
    chain_pose(chain, q + want_dq[:2], moved)
    here = np.empty(7)
    placement_pose(p, R, here)
    want = np.empty(7)
    touch_increment_kernel(moved, here, target, True, want)
    for attempt in range(2):
        dq = np.empty(7)
        out = np.empty(7)
        touch_correction_kernel(q, du, dv, gains, target, True, chain, dq, out)
        if np.allclose(out, want, rtol=0.0, atol=1e-12) and np.allclose(dq, want_dq, 0.0, 1e-12):
            return attempt > 0
        if attempt == 0:
            touch_correction_kernel.recompile()  # a stale cache: compile afresh
    raise RuntimeError("touch_correction_kernel disagrees with the kinematics kernels it calls "
                       "even after recompiling")
