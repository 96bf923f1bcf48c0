"""Compiled (numba) part of the weighted EM's E-step: log-sum-exp and responsibilities.

After the one GEMM of an E-step (:class:`tpc_hw.policy.gmm._Work`) gives the log joint
densities ``lj[k, j] = log(pi_k N(z_j | mu_k, S_k))`` (K, N), the rest is per row j: the max
over k, ``exp`` of the shifted values (skipped below -746, where it underflows to exactly 0),
their sum, its log and the scaling of row j's responsibilities by ``w_j / s_j``. In numpy that
is eight passes over the (K, N) array with temporaries and a masked ``exp`` (~110 us per
iteration at K = 8, N = 800, a third of the E-step); here it is one pass.

The operations and their order are numpy's: the max is exact, the sum over k runs in k order
as numpy's reduction over the leading axis of a C-ordered array does, and ``exp``/``log`` are
the C library's, which numpy's float64 ``exp``/``log`` also call on a CPU without AVX-512 (this
one; with AVX-512 numpy has its own SIMD versions and the last bit may differ, which only
rounding-robust results tolerate). No fast-math. The dot product ``w @ lse`` stays in numpy.

Hand-written: no library fuses a log-sum-exp with the responsibility scaling in place.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

UNDERFLOW = -746.0
"""Below this, ``exp`` is exactly 0 in float64 (the smallest subnormal is exp(-744.4))."""


@njit(cache=True, fastmath=False)
def responsibilities(lj: np.ndarray, w: np.ndarray, lse: np.ndarray) -> None:
    """In place: ``lj`` (K, N) log joint densities -> weighted responsibilities
    ``w_j p_kj`` (K, N); ``lse`` (N,) <- ``log sum_k exp(lj[k, j])`` (log p(z_j), nats)."""
    k, n = lj.shape
    for j in range(n):
        m = lj[0, j]
        for i in range(1, k):
            x = lj[i, j]
            if x > m or x != x:  # a NaN propagates, as in numpy's max
                m = x
        s = 0.0
        for i in range(k):
            x = lj[i, j] - m
            e = math.exp(x) if x > UNDERFLOW else 0.0
            lj[i, j] = e
            s += e
        lse[j] = m + math.log(s)
        r = w[j] / s
        for i in range(k):
            lj[i, j] *= r


def warm() -> None:
    """Compile (or load from numba's cache) the kernel once per process."""
    responsibilities(np.zeros((2, 3)), np.ones(3), np.empty(3))
