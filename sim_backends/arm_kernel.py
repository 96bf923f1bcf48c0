"""Compiled (numba) physics substeps and measurement of the simulated arm
(:mod:`tpc_hw.sim_backends.arm`).

One substep of length ``dt`` (s), per joint: the exact first-order velocity tracking
``q <- q + ref dt + (dq - ref) tau (1 - a)``, ``dq <- ref + (dq - ref) a`` with
``a = exp(-dt / tau)``, then the hard position limits (a joint beyond ``q_min``/``q_max`` is
put on the limit and stopped). In a position stream the reference is recomputed before every
substep, ``ref = clip(kp (q_ref - q), -dq_max, dq_max)``.

In numpy each substep is a dozen calls on 7-vectors (~15-20 us of interpreter work for ~100
flops, 4 substeps per period of the lab's loop); here ``n`` substeps are one call, and so is a
measurement (noise and encoder quantisation, :func:`measure`). The
operations and their order are those of the numpy formulas (IEEE double, no fast-math, no
contraction into FMA), so the joint streams are bit-identical
(``tests/sim/test_sim_arm_speed_bit_exact.py`` compares them with the plain formulas).
``a`` and ``gain = tau (1 - a)`` come from the caller (``math.exp`` in Python, cached per
substep length).

Hand-written: no library integrates this first-order model with hard stops.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def substeps(q: np.ndarray, dq: np.ndarray, ref: np.ndarray, q_ref: np.ndarray,
             position: bool, kp: float, dq_max: np.ndarray, q_min: np.ndarray,
             q_max: np.ndarray, dt: float, a: float, gain: float, n: int) -> None:
    """``n`` substeps of ``dt`` s on ``q`` (rad) and ``dq`` (rad/s), in place. Velocity mode
    (``position`` false): the reference ``ref`` (rad/s); position mode: ``ref`` is scratch and
    the reference follows ``q_ref`` (rad) with gain ``kp`` (1/s) within ``dq_max``."""
    m = q.shape[0]
    for _ in range(n):
        if position:
            for i in range(m):
                v = kp * (q_ref[i] - q[i])
                lo = -dq_max[i]
                hi = dq_max[i]
                # np.clip(v, lo, hi) = min(max(v, lo), hi)
                v = v if v > lo else lo
                ref[i] = v if v < hi else hi
        for i in range(m):
            r = ref[i]
            diff = dq[i] - r
            qn = q[i] + r * dt + diff * gain
            dqn = r + diff * a
            if qn < q_min[i]:
                qn = q_min[i]
                dqn = 0.0
            elif qn > q_max[i]:
                qn = q_max[i]
                dqn = 0.0
            q[i] = qn
            dq[i] = dqn


@njit(cache=True, fastmath=False)
def measure(q: np.ndarray, dq: np.ndarray, noise: np.ndarray, row: int, noise_rad: float,
            noise_dq: float, res: float, inv_res: float, q_out: np.ndarray,
            dq_out: np.ndarray) -> None:
    """A measurement: ``q_out`` = ``q`` (rad) plus ``noise_rad`` times the first 7 draws of
    ``noise[row]``, rounded to the encoder step ``res`` (rad; none if 0; ``inv_res`` = 1/res,
    the multiplication numpy's ``(q * (1 / res)).round() * res`` does); ``dq_out`` = ``dq``
    (rad/s) plus ``noise_dq`` times the next 7 draws."""
    m = q.shape[0]
    for i in range(m):
        x = q[i] + noise_rad * noise[row, i]
        if res > 0:
            x = np.rint(x * inv_res) * res  # ndarray.round(): half to even
        q_out[i] = x
        dq_out[i] = dq[i] + noise_dq * noise[row, m + i]


def warm() -> None:
    """Compile (or load from numba's cache) the kernel once per process."""
    z = np.zeros(7)
    one = np.ones(7)
    substeps(z.copy(), z.copy(), z.copy(), z, False, 1.0, one, -one, one, 0.001, 0.9, 0.1, 1)
    measure(z, z, np.zeros((1, 14)), 0, 1e-4, 1e-3, 1e-4, 1e4, np.empty(7), np.empty(7))
