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


@njit(cache=True, fastmath=False)
def e_coefficients(priors: np.ndarray, means: np.ndarray, chol: np.ndarray, iu0: np.ndarray,
                   iu1: np.ndarray, quad: np.ndarray, coef: np.ndarray) -> None:
    """``coef`` (K, P + D + 1), P = D (D+1) / 2: per component k, with the precision
    ``P_k = S_k^-1`` from the lower Cholesky factor ``chol[k]`` (``S_k = L L^T``,
    ``P_k = L^-T L^-1``): ``quad[p] P_k[iu0[p], iu1[p]]`` (the packed upper triangle), then
    ``P_k mu_k`` and ``log pi_k - 0.5 (D log 2 pi + log |S_k|) - 0.5 mu_k^T P_k mu_k``, the
    row that the E-step's GEMM with the features ``[x_a x_b, x, 1]`` turns into
    ``log(pi_k N(x | mu_k, S_k))``."""
    k_n, d = means.shape
    n_sq = iu0.shape[0]
    linv = np.empty((d, d))
    prec = np.empty((d, d))
    pm = np.empty(d)
    log_2pi = math.log(2.0 * math.pi)
    for k in range(k_n):
        lk = chol[k]
        # L^-1 by forward substitution, column by column (lower triangular)
        for c in range(d):
            for r in range(d):
                if r < c:
                    linv[r, c] = 0.0
                elif r == c:
                    linv[r, c] = 1.0 / lk[r, r]
                else:
                    acc = 0.0
                    for m in range(c, r):
                        acc += lk[r, m] * linv[m, c]
                    linv[r, c] = -acc / lk[r, r]
        # P = L^-T L^-1: P[a, b] = sum_{r >= max(a, b)} linv[r, a] linv[r, b]
        for a in range(d):
            for b in range(a, d):
                acc = 0.0
                for r in range(b, d):
                    acc += linv[r, a] * linv[r, b]
                prec[a, b] = acc
                prec[b, a] = acc
        mu = means[k]
        quad_form = 0.0
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += prec[a, b] * mu[b]
            pm[a] = acc
            quad_form += acc * mu[a]
        for p in range(n_sq):
            coef[k, p] = prec[iu0[p], iu1[p]] * quad[p]
        for a in range(d):
            coef[k, n_sq + a] = pm[a]
        logdet = 0.0
        for a in range(d):
            logdet += math.log(lk[a, a])
        logpi = math.log(priors[k]) if priors[k] > 0.0 else -np.inf
        coef[k, n_sq + d] = logpi - 0.5 * (d * log_2pi + 2.0 * logdet) - 0.5 * quad_form


@njit(cache=True, fastmath=False)
def m_parameters(mom: np.ndarray, unpack: np.ndarray, reg: np.ndarray, eps: float,
                 priors: np.ndarray, means: np.ndarray, cov: np.ndarray,
                 chol: np.ndarray) -> bool:
    """The M-step from the moments ``mom`` (K, P + D + 1) = ``(w p)^T [x_a x_b, x, 1]``
    (centred rows): ``E_k = mom[k, -1] + eps``, ``pi_k = E_k / sum E``, ``mu_k``, ``S_k =
    E[x x^T] - mu mu^T + diag(reg)`` (``unpack``: (D*D,) column of each (a, b)) and its lower
    Cholesky factor into ``chol``; False (outputs partly written) if some ``S_k`` is not
    positive definite."""
    k_n, d = means.shape
    n_sq = mom.shape[1] - d - 1
    total = 0.0
    for k in range(k_n):
        total += mom[k, -1] + eps
    for k in range(k_n):
        nk = mom[k, -1] + eps
        priors[k] = nk / total
        for a in range(d):
            means[k, a] = mom[k, n_sq + a] / nk
        for a in range(d):
            for b in range(d):
                cov[k, a, b] = mom[k, unpack[a * d + b]] / nk - means[k, a] * means[k, b]
            cov[k, a, a] += reg[a]
        # Cholesky-Banachiewicz, lower
        lk = chol[k]
        for r in range(d):
            for c in range(r + 1):
                acc = cov[k, r, c]
                for m in range(c):
                    acc -= lk[r, m] * lk[c, m]
                if r == c:
                    if not acc > 0.0:  # also NaN
                        return False
                    lk[r, r] = math.sqrt(acc)
                else:
                    lk[r, c] = acc / lk[c, c]
            for c in range(r + 1, d):
                lk[r, c] = 0.0
    return True


def warm() -> None:
    """Compile (or load from numba's cache) the kernels once per process."""
    d = 2
    iu = np.triu_indices(d)
    quad = np.where(iu[0] == iu[1], -0.5, -1.0)
    chol = np.broadcast_to(np.eye(d), (1, d, d)).copy()
    coef = np.empty((1, len(iu[0]) + d + 1))
    e_coefficients(np.ones(1), np.zeros((1, d)), chol, iu[0], iu[1], quad, coef)
    responsibilities(np.zeros((2, 3)), np.ones(3), np.empty(3))
    unpack = np.array([0, 1, 1, 2])
    m_parameters(np.ones((1, len(iu[0]) + d + 1)), unpack, np.ones(d), 1e-15, np.empty(1),
                 np.empty((1, d)), np.empty((1, d, d)), np.empty((1, d, d)))
