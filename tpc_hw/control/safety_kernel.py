"""Compiled (numba) kernel of :meth:`SafetySupervisor.limit`: the per-joint limits of one cycle.

The reference (``SafetySupervisor._limit_reference``) is a Python loop over the 7 joints on
floats, plus the hand-speed cap as a (3, 7) matrix product: ~40 us per 1 kHz cycle of
interpreter work for a few hundred flops. :func:`limit_kernel` performs the same per-joint
operations in the same order (IEEE double, no fast-math); only the hand-speed product sums in
another order than BLAS, so results agree to rounding (``tests/control/test_kernels.py``
compares them on random inputs). Figures in ``docs/realtime.md``.

Units: joint positions rad, velocities rad/s, accelerations rad/s^2, ``dt`` s; ``jac_v`` the
(3, 7) linear part of the hand Jacobian (m/s per rad/s), ``cap`` m/s, applied when ``use_cap``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

ACCELERATION = 1
JERK = 2
VELOCITY = 4
POSITION = 8
HAND_SPEED = 16
NON_FINITE = 32
"""``dq`` has a NaN or inf: nothing written; the caller stops the arm."""


@njit(cache=True, fastmath=False)
def limit_kernel(
    q: np.ndarray,
    dq: np.ndarray,
    dq_prev: np.ndarray,
    ddq_prev: np.ndarray,
    a_max: np.ndarray,
    j_dt: np.ndarray,
    v_max: np.ndarray,
    acc_tol: np.ndarray,
    q_lo: np.ndarray,
    q_hi: np.ndarray,
    dt: float,
    tol: float,
    jac_v: np.ndarray,
    use_cap: bool,
    cap: float,
    out: np.ndarray,
    ddq: np.ndarray,
) -> int:
    """Writes the safe ``out`` (n,) and ``ddq`` (n,); returns the bit set of limits that acted."""
    flags = 0
    n = dq.shape[0]
    for i in range(n):
        if not math.isfinite(dq[i]):
            return NON_FINITE
    for i in range(n):
        v = dq[i]
        vp = dq_prev[i]
        ap = ddq_prev[i]
        am = a_max[i]
        jd = j_dt[i]
        vm = v_max[i]
        if v * vp < 0.0 or abs(v) > abs(vp):
            a = (v - vp) / dt
            ac = min(max(max(a, -am), ap - jd), min(am, ap + jd))
            if abs(a - ac) > acc_tol[i]:
                v = vp + ac * dt
                if abs(a) > am * tol:
                    flags |= ACCELERATION
                else:
                    flags |= JERK
        if abs(v) > vm * tol:
            flags |= VELOCITY
        v = min(max(v, -vm), vm)
        d_up = max(q_hi[i] - q[i], 0.0)
        d_dn = max(q[i] - q_lo[i], 0.0)
        v_up = min(math.sqrt(2.0 * am * d_up), d_up / dt)
        v_dn = min(math.sqrt(2.0 * am * d_dn), d_dn / dt)
        if v > v_up + 1e-12 or v < -v_dn - 1e-12:
            flags |= POSITION
            v = min(max(v, -v_dn), v_up)
        out[i] = v
    if use_cap:
        s2 = 0.0
        for r in range(3):
            vr = 0.0
            for i in range(n):
                vr += jac_v[r, i] * out[i]
            s2 += vr * vr
        speed = math.sqrt(s2)
        if speed > cap * tol:
            f = cap / speed
            for i in range(n):
                out[i] = out[i] * f
            flags |= HAND_SPEED
    for i in range(n):
        ddq[i] = (out[i] - dq_prev[i]) / dt
    return flags


@njit(cache=True, fastmath=False)
def limit_packed_kernel(
    q: np.ndarray,
    dq: np.ndarray,
    dq_prev: np.ndarray,
    ddq_prev: np.ndarray,
    lim: np.ndarray,
    dt: float,
    tol: float,
    jac_v: np.ndarray,
    use_cap: bool,
    cap: float,
    res: np.ndarray,
) -> int:
    """:func:`limit_kernel` with the supervisor's constants packed in ``lim`` (6, n): rows
    ``a_max``, ``j_dt``, ``v_max``, ``acc_tol``, ``q_lo``, ``q_hi``; writes ``res`` (2, n):
    the safe velocity and its acceleration. The same arithmetic (the same function), 11
    arguments to unbox per cycle instead of 17."""
    return limit_kernel(q, dq, dq_prev, ddq_prev, lim[0], lim[1], lim[2], lim[3], lim[4],
                        lim[5], dt, tol, jac_v, use_cap, cap, res[0], res[1])


CORRECTION_BAD = 1
""":func:`clamp_correction_kernel`: ``delta_eps`` has a NaN or inf (zeros written)."""
CORRECTION_CLAMPED = 2
""":func:`clamp_correction_kernel`: a part of ``delta_eps`` was scaled to its bound."""


@njit(cache=True, fastmath=False)
def clamp_correction_kernel(eps: np.ndarray, max_m: float, max_quat: float,
                            out: np.ndarray) -> int:
    """``SafetySupervisor.clamp_correction`` of a (7,) ``eps`` into ``out``, same operations:
    the position part scaled to norm ``max_m`` (m), the quaternion part to ``max_quat``; a
    non-finite ``eps`` gives zeros. Returns 0, :data:`CORRECTION_CLAMPED` or
    :data:`CORRECTION_BAD`."""
    for i in range(7):
        if not math.isfinite(eps[i]):
            for k in range(7):
                out[k] = 0.0
            return CORRECTION_BAD
    for i in range(7):
        out[i] = eps[i]
    st = 0
    x, y, z = eps[0], eps[1], eps[2]
    nrm = math.sqrt(x * x + y * y + z * z)
    if nrm > max_m:
        f = max_m / nrm
        for i in range(3):
            out[i] = out[i] * f
        st = CORRECTION_CLAMPED
    a, b, c, d = eps[3], eps[4], eps[5], eps[6]
    nrm = math.sqrt(a * a + b * b + c * c + d * d)
    if nrm > max_quat:
        f = max_quat / nrm
        for i in range(3, 7):
            out[i] = out[i] * f
        st = CORRECTION_CLAMPED
    return st
