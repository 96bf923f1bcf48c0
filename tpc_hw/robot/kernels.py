"""Compiled (numba) kernel of the IK control step: the hot arithmetic of one 1 kHz cycle.

:meth:`tpc_hw.robot.ik.IkController.velocity_at` is a chain of ~60 small numpy calls on 6- and
7-vectors (pose error with ``log3``, task-velocity caps, the joint-limit avoidance term, the
weighted 6x7 SVD, damped pseudo-inverse and null-space projection, box and coupled-limit
checks, the velocity-limit scaling); each call costs 1-3 us of interpreter and dispatch overhead
for a few dozen flops. :func:`ik_velocity_kernel` does the same arithmetic in one compiled call
(a few us; the figures are in ``docs/realtime.md`` and ``./run bench robot``).

Scope: the kernel computes the common case completely, the first DLS solution when it crosses
no box limit and no coupled limit. When a joint would cross a limit (Baerlocher & Boulic's
clamping, the coupled-limit priority task) or the rotation error is within 0.01 rad of pi
(where ``log3`` needs its special branch), it says so and the caller runs the reference numpy
code (:class:`~tpc_hw.robot.ik.IkController`), so the two paths give the same result to
rounding (``tests/control/test_kernels.py`` compares them on random inputs).

Why numba and not a library call: no library offers this DLS step (see ``ik.py``), and the cost
is the Python glue, not the flops; numba compiles the same numpy-style code (its ``svd`` is
LAPACK's, as scipy's) without a C extension to build. ``cache=True`` keeps the compiled code
next to this module so later processes skip the compile (tens of seconds the first time on a
busy 2-core machine, ~1 s to load afterwards; :class:`~tpc_hw.robot.ik.IkController` does it
when it is built, never inside a cycle). The kernels keep the GIL (no ``nogil``): released for a
few microseconds it goes to the simulated devices' threads, and the loop then waits for it.

Units: ``q`` rad, ``p`` m, ``R`` rotation (3, 3) root frame, ``J`` (6, 7) hand Jacobian
(linear m/s, angular rad/s, root axes), ``target`` ``[x, y, z, qw, qx, qy, qz]`` root frame,
``dt`` s; outputs ``dq`` rad/s, ``e`` the 6-D pose error (m, rad).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

OK = 0
"""Status: ``dq`` is the final result."""
NEEDS_REFERENCE = 1
"""Status: a limit would be crossed (or the rotation error is near pi): run the reference code.
``e`` is filled (unless the target quaternion is invalid)."""
BAD_INPUT = 2
"""Status: the target quaternion is ~zero or not finite, or the pose error is not finite."""

NOT_FINITE = 3
"""Status of :func:`ik_step_kernel`: the step finished but ``dq`` is not finite (the caller
decides, as for the reference's result). :data:`OK` from it also means ``dq`` is finite."""

_LOG3_NEAR_PI = math.pi - 1e-2


@njit(cache=True, fastmath=False)
def pose_error_kernel(target: np.ndarray, p: np.ndarray, R: np.ndarray, e: np.ndarray) -> int:
    """``e = [x_t - p, log3(R_t R^T)]`` like ``kinematics.pose_error``; the status above."""
    w, x, y, z = target[3], target[4], target[5], target[6]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 1e-9 or not math.isfinite(n):
        return BAD_INPUT
    w /= n
    x /= n
    y /= n
    z /= n
    # R_t of the unit quaternion (Eigen's toRotationMatrix)
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    rt00, rt01, rt02 = 1.0 - (tyy + tzz), txy - twz, txz + twy
    rt10, rt11, rt12 = txy + twz, 1.0 - (txx + tzz), tyz - twx
    rt20, rt21, rt22 = txz - twy, tyz + twx, 1.0 - (txx + tyy)
    # M = R_t R^T: only the trace and the antisymmetric part are needed
    m00 = rt00 * R[0, 0] + rt01 * R[0, 1] + rt02 * R[0, 2]
    m11 = rt10 * R[1, 0] + rt11 * R[1, 1] + rt12 * R[1, 2]
    m22 = rt20 * R[2, 0] + rt21 * R[2, 1] + rt22 * R[2, 2]
    m21 = rt20 * R[1, 0] + rt21 * R[1, 1] + rt22 * R[1, 2]
    m12 = rt10 * R[2, 0] + rt11 * R[2, 1] + rt12 * R[2, 2]
    m02 = rt00 * R[2, 0] + rt01 * R[2, 1] + rt02 * R[2, 2]
    m20 = rt20 * R[0, 0] + rt21 * R[0, 1] + rt22 * R[0, 2]
    m10 = rt10 * R[0, 0] + rt11 * R[0, 1] + rt12 * R[0, 2]
    m01 = rt00 * R[1, 0] + rt01 * R[1, 1] + rt02 * R[1, 2]
    e[0] = target[0] - p[0]
    e[1] = target[1] - p[1]
    e[2] = target[2] - p[2]
    tr = m00 + m11 + m22
    ax, ay, az = m21 - m12, m02 - m20, m10 - m01  # 2 sin(theta) * axis
    s2 = math.sqrt(ax * ax + ay * ay + az * az)  # 2 sin(theta)
    theta = math.atan2(s2, tr - 1.0)
    if not math.isfinite(theta):
        return BAD_INPUT
    if theta >= _LOG3_NEAR_PI:
        return NEEDS_REFERENCE
    # theta / sin(theta), its Taylor series near 0 (relative error < 1e-16 below 1e-4)
    t = 1.0 + theta * theta / 6.0 if theta < 1e-4 else theta / math.sin(theta)
    e[3] = 0.5 * t * ax
    e[4] = 0.5 * t * ay
    e[5] = 0.5 * t * az
    for i in range(6):
        if not math.isfinite(e[i]):
            return BAD_INPUT
    return OK


@njit(cache=True, fastmath=False)
def ik_velocity_kernel(
    q: np.ndarray,
    p: np.ndarray,
    R: np.ndarray,
    J: np.ndarray,
    target: np.ndarray,
    dt: float,
    gain: float,
    v_max: float,
    w_max: float,
    w6: np.ndarray,
    mid: np.ndarray,
    inv_half: np.ndarray,
    null_gain: float,
    q_lo: np.ndarray,
    q_hi: np.ndarray,
    sigma_eps: float,
    damping_max: float,
    coupled: bool,
    C: np.ndarray,
    c_lb: np.ndarray,
    c_ub: np.ndarray,
    inv_dq_max: np.ndarray,
    dq: np.ndarray,
    e: np.ndarray,
) -> int:
    """One ``IkController.velocity_at`` step without twist (writes ``dq`` (7,), ``e`` (6,)).

    ``w6`` the task weights ``[1, 1, 1, r, r, r]``; ``mid``/``inv_half`` map ``q`` to [-1, 1];
    ``q_lo``/``q_hi`` the box limits with the margin; ``c_lb``/``c_ub`` the coupled bounds with
    the margin. Returns :data:`OK`, :data:`NEEDS_REFERENCE` or :data:`BAD_INPUT`.
    """
    st = pose_error_kernel(target, p, R, e)
    if st != OK:
        return st
    k = min(gain, 1.0 / dt)
    v = np.empty(6)
    for i in range(6):
        v[i] = k * e[i]
    n_lin = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n_lin > v_max:
        f = v_max / n_lin
        for i in range(3):
            v[i] *= f
    n_ang = math.sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5])
    if n_ang > w_max:
        f = w_max / n_ang
        for i in range(3, 6):
            v[i] *= f
    # secondary task: away from the joint limits
    z = np.empty(7)
    for j in range(7):
        s = min(max((q[j] - mid[j]) * inv_half[j], -1.0), 1.0)
        z[j] = -null_gain * (s * s * s)
    # weighted DLS with variable damping: Vt^T (f * (U^T vw) - Vt z) + z
    Jw = np.empty((6, 7))
    vw = np.empty(6)
    for i in range(6):
        vw[i] = v[i] * w6[i]
        for j in range(7):
            Jw[i, j] = J[i, j] * w6[i]
    U, s, Vt = np.linalg.svd(Jw, full_matrices=False)
    s_min = s[5]
    lam2 = 0.0
    if s_min < sigma_eps:
        r = s_min / sigma_eps
        lam2 = (1.0 - r * r) * damping_max * damping_max
    a = np.empty(6)
    for i in range(6):
        uv = 0.0
        for r6 in range(6):
            uv += U[r6, i] * vw[r6]
        vz = 0.0
        for j in range(7):
            vz += Vt[i, j] * z[j]
        a[i] = s[i] / (s[i] * s[i] + lam2) * uv - vz
    for j in range(7):
        acc = 0.0
        for i in range(6):
            acc += Vt[i, j] * a[i]
        dq[j] = acc + z[j]
    # any box limit crossed within dt: the reference code clamps
    for j in range(7):
        nxt = q[j] + dq[j] * dt
        if (nxt > q_hi[j] and dq[j] > 0.0) or (nxt < q_lo[j] and dq[j] < 0.0):
            return NEEDS_REFERENCE
    if coupled:
        for r7 in range(C.shape[0]):
            c = 0.0
            rr = 0.0
            for j in range(7):
                c += C[r7, j] * q[j]
                rr += C[r7, j] * dq[j]
            nxt = c + rr * dt
            if (nxt < c_lb[r7] and rr < 0.0) or (nxt > c_ub[r7] and rr > 0.0):
                return NEEDS_REFERENCE
    ratio = 0.0
    for j in range(7):
        ratio = max(ratio, abs(dq[j]) * inv_dq_max[j])
    if ratio > 1.0:
        for j in range(7):
            dq[j] /= ratio
    return OK


# the layout of ``IkController``'s packed parameters (:func:`ik_step_kernel`): scalars first,
# then the 6- and 7-vectors, then the coupled bounds (``C.shape[0]`` each) and 1/dq_max
P_GAIN, P_V_MAX, P_W_MAX, P_NULL_GAIN, P_SIGMA_EPS, P_DAMPING_MAX, P_COUPLED = range(7)
P_W6 = 7
P_MID = P_W6 + 6
P_INV_HALF = P_MID + 7
P_Q_LO = P_INV_HALF + 7
P_Q_HI = P_Q_LO + 7
P_C = P_Q_HI + 7
"""Offset of ``c_lb``; ``c_ub`` and ``inv_dq_max`` follow (see :func:`params_size`)."""


def params_size(n_coupled: int) -> int:
    """Length of the packed parameter vector for ``n_coupled`` coupled-limit rows."""
    return P_C + 2 * n_coupled + 7


@njit(cache=True, fastmath=False)
def ik_step_kernel(q: np.ndarray, p: np.ndarray, R: np.ndarray, J: np.ndarray,
                   target: np.ndarray, dt: float, params: np.ndarray, C: np.ndarray,
                   dq: np.ndarray, e: np.ndarray) -> int:
    """:func:`ik_velocity_kernel` with the controller's constants packed in ``params`` (the
    layout of the ``P_*`` offsets): 10 arguments to unbox per cycle instead of 24, the same
    arithmetic (the same function runs on views of ``params``). :data:`OK` only with a
    finite ``dq`` (else :data:`NOT_FINITE`)."""
    nc = C.shape[0]
    st = ik_velocity_kernel(
        q, p, R, J, target, dt, params[P_GAIN], params[P_V_MAX], params[P_W_MAX],
        params[P_W6:P_W6 + 6], params[P_MID:P_MID + 7], params[P_INV_HALF:P_INV_HALF + 7],
        params[P_NULL_GAIN], params[P_Q_LO:P_Q_LO + 7], params[P_Q_HI:P_Q_HI + 7],
        params[P_SIGMA_EPS], params[P_DAMPING_MAX], params[P_COUPLED] != 0.0, C,
        params[P_C:P_C + nc], params[P_C + nc:P_C + 2 * nc],
        params[P_C + 2 * nc:P_C + 2 * nc + 7], dq, e,
    )
    if st == OK:
        for j in range(7):
            if not math.isfinite(dq[j]):
                return NOT_FINITE
    return st
