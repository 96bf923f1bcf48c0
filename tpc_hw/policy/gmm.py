"""Gaussian mixture over TPC rows z = [tau, x, y, z, qw, qx, qy, qz], fitted by weighted EM.

Why our own: no well-kept library fits a GMM with per-sample weights. scikit-learn's
``GaussianMixture.fit`` has no ``sample_weight`` (scikit-learn#15647, PR #17130 unmerged), gmr
and pbdlib-python take none either. The weighted EM of 002 Table 2.2 is ~100 lines of numpy.

Weighted EM (002 Table 2.2), weights w_j >= 0 with frequency semantics (a weight of 2 means the
row counts as seen twice; Gebru et al., sklearn #17130): E-step p_kj = pi_k N(z_j | mu_k, S_k) /
sum_i pi_i N(z_j | mu_i, S_i) in the log domain (log-sum-exp); E_k = sum_j w_j p_kj; M-step
pi_k = E_k / sum_j w_j, mu_k = sum_j w_j p_kj z_j / E_k, S_k = sum_j w_j p_kj (z_j - mu_k)
(z_j - mu_k)^T / E_k + diag(reg). Hence a zero weight is the row removed and an integer weight
is the row duplicated, exactly; unit weights are plain EM.

Numerics:
- Densities through the Cholesky factor of each covariance (log-det from its diagonal); a fit's
  E-step and M-step are one GEMM each over per-row features (see ``_Work``).
- Regulariser, per dimension: ``reg_d = reg_covar + reg_rel * var_d`` (var_d the weighted
  variance of column d). A unit quaternion hardly varies along its radial direction, so every
  4x4 quaternion block is nearly singular (eigenvalues ~1e-9); ``reg_covar`` (1e-6, as in
  scikit-learn) sets that eigenvalue. If a Cholesky still fails, reg is raised tenfold (from at
  least 1e-10 var_d) and the step retried, at most 6 times; ``GMM.reg`` records what was used.
- Convergence: change of the weighted mean log-likelihood below ``tol`` (1e-4, Calinon's EM_GMM)
  after at least ``min_iter`` iterations, at most ``max_iter``.
- Initialisation: equal time bins along column 0 (Calinon ``init_GMM_timeBased``; the default,
  deterministic) or weighted k-means++ with Lloyd iterations on standardised columns (seeded).
- BIC = -2 sum_j w_j log p(z_j) + n_par log(sum_j w_j), n_par = (K-1) + K D + K D(D+1)/2; with unit
  weights this is scikit-learn's ``GaussianMixture.bic``.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from threadpoolctl import ThreadpoolController

from tpc_hw.policy.em_kernel import e_coefficients, m_parameters, responsibilities
from tpc_hw.policy.errors import DegenerateDataError, PolicyError

LOG_2PI = math.log(2.0 * math.pi)
_EPS = 10.0 * np.finfo(float).eps
_MAX_REG_RETRIES = 6
_THREADS: ThreadpoolController | None = None


def one_blas_thread() -> Any:
    """Context manager limiting BLAS to one thread (threadpoolctl).

    EM products here are ~1 MFLOP: a second thread never pays off, and on a loaded 2-core
    machine OpenBLAS threads slowed a K=10 fit from 0.11 s to 1.8 s (measured; the anchors
    report 15-55x for scikit-learn under load).
    """
    global _THREADS
    if _THREADS is None:
        _THREADS = ThreadpoolController()
    return _THREADS.limit(limits=1, user_api="blas")


@dataclass(eq=False)
class GMM:
    """A fitted (or given) Gaussian mixture. Units are those of the data columns.

    Attributes:
        priors: (K,) mixing weights gamma_k, summing to 1.
        means: (K, D) component means mu_k.
        covariances: (K, D, D) full covariances S_k (symmetric positive definite).
        reg: (D,) diagonal regulariser used by the fit (zeros if not fitted).
        log_likelihood: weighted total log-likelihood sum_j w_j log p(z_j) of the fit data.
        n_samples: sum of the fit weights (the frequency-weighted sample count).
        n_iter: EM iterations run; converged: whether the tolerance was reached.
        bic_scores: K -> BIC of every K tried by :func:`select_by_bic` (empty otherwise).
    """

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    reg: np.ndarray | None = None
    log_likelihood: float = float("nan")
    n_samples: float = float("nan")
    n_iter: int = 0
    converged: bool = False
    bic_scores: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.priors = np.asarray(self.priors, dtype=float).reshape(-1)
        self.means = np.atleast_2d(np.asarray(self.means, dtype=float))
        self.covariances = np.asarray(self.covariances, dtype=float)
        k, d = self.means.shape
        if self.priors.shape != (k,) or self.covariances.shape != (k, d, d):
            raise PolicyError(f"inconsistent GMM shapes: priors {self.priors.shape}, means "
                              f"{self.means.shape}, covariances {self.covariances.shape}")
        for name in ("priors", "means", "covariances"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise PolicyError(f"GMM {name} contain NaN or inf")
        if np.any(self.priors < 0) or abs(self.priors.sum() - 1.0) > 1e-6:
            raise PolicyError("GMM priors must be >= 0 and sum to 1")
        self.reg = np.zeros(d) if self.reg is None else np.asarray(self.reg, dtype=float)
        try:
            self.cholesky  # noqa: B018  (validates positive definiteness now)
        except np.linalg.LinAlgError as exc:
            raise PolicyError("GMM covariances must be symmetric positive definite") from exc

    @property
    def n_components(self) -> int:
        return len(self.priors)

    @property
    def n_features(self) -> int:
        return self.means.shape[1]

    @property
    def n_parameters(self) -> int:
        """Free parameters of a full-covariance mixture: (K-1) + K D + K D (D+1) / 2."""
        k, d = self.n_components, self.n_features
        return (k - 1) + k * d + k * d * (d + 1) // 2

    @cached_property
    def cholesky(self) -> np.ndarray:
        """(K, D, D) lower Cholesky factors of the covariances."""
        return np.linalg.cholesky(self.covariances)

    def log_joint(self, X: np.ndarray) -> np.ndarray:
        """(N, K) log(pi_k N(x_j | mu_k, S_k)) for rows X (N, D)."""
        return _log_joint(np.asarray(X, dtype=float), self.priors, self.means, self.cholesky)

    def log_prob(self, X: np.ndarray) -> np.ndarray:
        """(N,) log density log p(x_j) of rows X (N, D)."""
        return _logsumexp(self.log_joint(np.atleast_2d(X)))

    def score(self, X: np.ndarray, w: np.ndarray | None = None) -> float:
        """Weighted mean log-likelihood of rows X (nats per sample)."""
        lp = self.log_prob(X)
        w = np.ones(len(lp)) if w is None else np.asarray(w, dtype=float)
        return float(w @ lp / w.sum())

    def bic(self, X: np.ndarray, w: np.ndarray | None = None) -> float:
        """Bayesian information criterion on (X, w), frequency-weighted (see module docstring)."""
        lp = self.log_prob(X)
        w = np.ones(len(lp)) if w is None else np.asarray(w, dtype=float)
        return -2.0 * float(w @ lp) + self.n_parameters * math.log(float(w.sum()))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for :mod:`tpc_hw.store` (see :meth:`from_arrays`)."""
        return {"priors": self.priors, "means": self.means, "covariances": self.covariances,
                "reg": self.reg}

    def to_meta(self) -> dict[str, Any]:
        return {"log_likelihood": self.log_likelihood, "n_samples": self.n_samples,
                "n_iter": self.n_iter, "converged": self.converged,
                "bic_scores": {str(k): v for k, v in self.bic_scores.items()}}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> GMM:
        return cls(arrays["priors"], arrays["means"], arrays["covariances"], reg=arrays["reg"],
                   log_likelihood=float(meta.get("log_likelihood", float("nan"))),
                   n_samples=float(meta.get("n_samples", float("nan"))),
                   n_iter=int(meta.get("n_iter", 0)), converged=bool(meta.get("converged")),
                   bic_scores={int(k): float(v) for k, v in meta.get("bic_scores", {}).items()})


# ---------------------------------------------------------------------- numerics
def _logsumexp(a: np.ndarray) -> np.ndarray:
    m = a.max(axis=1)
    return m + np.log(np.exp(a - m[:, None]).sum(axis=1))


def _log_joint(X: np.ndarray, priors: np.ndarray, means: np.ndarray, chol: np.ndarray
               ) -> np.ndarray:
    """(N, K) log(pi_k N(x | mu_k, S_k)) from the Cholesky factors L_k (S_k = L_k L_k^T)."""
    k, d = means.shape
    winv = np.linalg.inv(chol).transpose(0, 2, 1)            # (K, D, D): y = (x - mu) @ L^-T
    wcat = winv.transpose(1, 0, 2).reshape(d, k * d)          # all components in one GEMM
    offs = np.einsum("kd,kde->ke", means, winv).reshape(-1)
    y = (X @ wcat - offs).reshape(-1, k, d)
    maha = np.einsum("nkd,nkd->nk", y, y)
    return _log_norm(priors, chol) - 0.5 * maha


def _log_norm(priors: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """(K,) log pi_k - 0.5 (D log 2 pi + log |S_k|)."""
    d = chol.shape[-1]
    logdet = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    if priors.min() > 0.0:   # always in a fit (E_k > 0); skips the errstate context
        logpi = np.log(priors)
    else:
        with np.errstate(divide="ignore"):
            logpi = np.log(priors)
    return logpi - 0.5 * (d * LOG_2PI + logdet)


class _Work:
    """Per-fit work arrays: rows centred on their weighted mean, and their features.

    The features of row x_j are Z_j = [x_a x_b (a <= b, D(D+1)/2), x (D), 1]. An E-step is then
    one GEMM C @ Z^T with C_k = [-0.5 P_k,aa | -P_k,ab (a < b), P_k mu_k, -0.5 mu_k^T P_k mu_k
    + log pi_k - 0.5 log|2 pi S_k|] (P_k = S_k^-1), which gives log(pi_k N(x_j | mu_k, S_k))
    directly; an M-step one GEMM (w p)^T @ Z, which gives each component's second moments, first
    moments and total weight E_k together (~0.5 MFLOP each at N=1000, D=8, K=5). Centring keeps
    the cancellation in E[x x^T] - mu mu^T small (column magnitudes of at most a few units).
    """

    def __init__(self, X: np.ndarray, w: np.ndarray) -> None:
        self.raw = X
        self.w = w
        self.reg_floor = 1e-10 * _weighted_var(X, w)     # first step when reg starts at 0
        self.offset = w @ X / w.sum()
        self.X = X - self.offset
        n, d = X.shape
        self.iu = np.triu_indices(d)
        self.n_sq = len(self.iu[0])
        self.Z = np.empty((n, self.n_sq + d + 1))
        np.multiply(self.X[:, self.iu[0]], self.X[:, self.iu[1]], out=self.Z[:, :self.n_sq])
        self.Z[:, self.n_sq:-1] = self.X
        self.Z[:, -1] = 1.0
        self.ZT = np.ascontiguousarray(self.Z.T)
        # quadratic coefficients: -0.5 on the diagonal, -1 off it (each pair a < b counted once)
        self.quad = np.where(self.iu[0] == self.iu[1], -0.5, -1.0)
        # (a, b) -> column of Z, both triangles: the covariance from the packed second moments
        full = np.empty((d, d), dtype=int)
        full[self.iu] = np.arange(self.n_sq)
        full[self.iu[1], self.iu[0]] = np.arange(self.n_sq)
        self.unpack = full.reshape(-1)
        self.lse = np.empty(n)
        self._bufs: dict[tuple[str, int], np.ndarray] = {}

    def e_step(self, priors: np.ndarray, means: np.ndarray, chol: np.ndarray
               ) -> tuple[float, np.ndarray]:
        """Weighted total log-likelihood and weighted responsibilities w_j p_kj (K, N) (means
        are centred; what :meth:`m_step_chol` takes). The responsibilities are a work buffer
        of this object, overwritten by the next E-step.

        The coefficients C and the log-sum-exp over the K components run compiled
        (:mod:`tpc_hw.policy.em_kernel`), the GEMM C @ Z^T in BLAS.
        """
        k = len(priors)
        coef = self._buffer(("coef", k), (k, self.Z.shape[1]))
        e_coefficients(priors, means, chol, self.iu[0], self.iu[1], self.quad, coef)
        lj = self._buffer(("lj", k), (k, len(self.w)))
        np.matmul(coef, self.ZT, out=lj)
        responsibilities(lj, self.w, self.lse)
        return float(self.w @ self.lse), lj

    def _buffer(self, key: tuple[str, int], shape: tuple[int, int]) -> np.ndarray:
        """A work array of the E-step (one per K, reused by its iterations)."""
        buf = self._bufs.get(key)
        if buf is None:
            buf = self._bufs[key] = np.empty(shape)
        return buf

    def m_step_chol(self, rw: np.ndarray, reg: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """M-step from weighted responsibilities w_j p_kj (K, N): priors, centred means,
        covariances, their Cholesky factors and the reg used; reg is raised tenfold while a
        covariance is not positive definite (at most _MAX_REG_RETRIES times)."""
        k, d = len(rw), self.X.shape[1]
        mom = rw @ self.Z                          # (K, D(D+1)/2 + D + 1)
        for _ in range(_MAX_REG_RETRIES + 1):
            priors, means = np.empty(k), np.empty((k, d))
            cov, chol = np.empty((k, d, d)), np.empty((k, d, d))
            if m_parameters(mom, self.unpack, reg, _EPS, priors, means, cov, chol):
                return priors, means, cov, chol, reg
            reg = np.maximum(reg * 10.0, self.reg_floor)
        raise DegenerateDataError("covariance not positive definite even with reg raised "
                                  f"to {reg.max():.3g}; the data are degenerate")


def _validate(X: np.ndarray, w: np.ndarray | None, K: int) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] == 0:
        raise PolicyError(f"X must be a non-empty (N, D) array, got shape {X.shape}")
    n, d = X.shape
    w = np.ones(n) if w is None else np.asarray(w, dtype=float).reshape(-1)
    if w.shape != (n,):
        raise PolicyError(f"w must be ({n},), got {w.shape}")
    if not np.all(np.isfinite(X)):
        bad = np.argwhere(~np.isfinite(X))[0]
        raise DegenerateDataError(f"X contains NaN or inf (first at row {bad[0]}, column {bad[1]})")
    if not np.all(np.isfinite(w)) or np.any(w < 0.0):
        raise DegenerateDataError("weights must be finite and >= 0")
    _check_k(K)
    keep = w > 0.0
    X, w = X[keep], w[keep]
    _check_size(len(X), d, K)
    var = _weighted_var(X, w)
    scale = np.maximum(1.0, np.abs(X).max(axis=0)) ** 2
    const = np.flatnonzero(var <= 1e-14 * scale)
    if len(const):
        raise DegenerateDataError(f"column(s) {const.tolist()} are constant: their covariance "
                                  "is singular; drop them or re-express the data")
    return X, w


def _check_k(K: Any) -> None:
    if not isinstance(K, int | np.integer) or K < 1:
        raise PolicyError(f"K must be a positive integer, got {K!r}")


def _check_size(n: int, d: int, K: int) -> None:
    need = max(d + 1, 2 * int(K))
    if n < need:
        raise DegenerateDataError(f"too few points with positive weight for K={K} in D={d}: "
                                  f"{n} < {need} (need max(D+1, 2K))")


def _weighted_var(X: np.ndarray, w: np.ndarray) -> np.ndarray:
    m = w @ X / w.sum()
    return w @ (X - m) ** 2 / w.sum()


# ---------------------------------------------------------------------- initialisation
def _time_bins_resp(X: np.ndarray, w: np.ndarray, K: int) -> np.ndarray:
    """Hard responsibilities from K equal-width bins of column 0 (time)."""
    t = X[:, 0]
    edges = np.linspace(t.min(), t.max(), K + 1)
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, K - 1)
    if np.any(np.bincount(idx, weights=w, minlength=K) <= 0.0):
        # An empty bin (gaps in time): split at weighted quantiles instead.
        order = np.argsort(t, kind="stable")
        cw = np.cumsum(w[order]) / w.sum()
        idx = np.empty(len(t), dtype=int)
        idx[order] = np.minimum((cw * K - 1e-12).astype(int), K - 1)
    return np.eye(K)[idx]


def _kmeans_resp(X: np.ndarray, w: np.ndarray, K: int, rng: np.random.Generator,
                 n_lloyd: int = 20) -> np.ndarray:
    """Hard responsibilities from weighted k-means++ + Lloyd on standardised columns."""
    Z = (X - w @ X / w.sum()) / np.sqrt(_weighted_var(X, w))
    centres = [Z[rng.choice(len(Z), p=w / w.sum())]]
    d2 = ((Z - centres[0]) ** 2).sum(axis=1)
    for _ in range(1, K):
        p = w * d2
        c = Z[rng.choice(len(Z), p=p / p.sum())] if p.sum() > 0 else Z[rng.integers(len(Z))]
        centres.append(c)
        d2 = np.minimum(d2, ((Z - c) ** 2).sum(axis=1))
    C = np.array(centres)
    lab = np.zeros(len(Z), dtype=int)
    for it in range(n_lloyd):
        new = ((Z[:, None, :] - C[None]) ** 2).sum(axis=2).argmin(axis=1)
        if it and np.array_equal(new, lab):
            break
        lab = new
        for k in range(K):
            m = lab == k
            if w[m].sum() > 0:
                C[k] = w[m] @ Z[m] / w[m].sum()
    return np.eye(K)[lab]


# ---------------------------------------------------------------------- public API
def fit_gmm(
    X: np.ndarray,
    w: np.ndarray | None,
    K: int,
    seed: int = 0,
    *,
    init: str | GMM = "time",
    tol: float = 1e-4,
    min_iter: int = 5,
    max_iter: int = 200,
    reg_covar: float = 1e-6,
    reg_rel: float = 0.0,
) -> GMM:
    """Fit a K-component full-covariance GMM to rows X (N, D) with weights w (N,) by weighted EM.

    Args:
        X: data rows (units of the columns; for TPC [tau s, xyz m, q wxyz]).
        w: per-row weights >= 0 (None: all 1). Rows with weight 0 are ignored entirely.
        K: number of components.
        seed: seed of the k-means++ initialisation (the time-bin one is deterministic).
        init: "time" (equal time bins on column 0), "kmeans", or a GMM giving the start values.
        tol: stop when the weighted mean log-likelihood changes by less (nats per sample).
        min_iter, max_iter: bounds on the number of EM iterations (max_iter >= 1).
        reg_covar, reg_rel: diagonal regulariser reg_d = reg_covar + reg_rel * var_d.

    Raises:
        DegenerateDataError: NaN/inf, negative weights, too few points, a constant column.
    """
    X, w = _validate(X, w, K)
    with one_blas_thread():
        return _fit(_Work(X, w), K, seed, init, tol, min_iter, max_iter, reg_covar, reg_rel)


def _fit(work: _Work, K: int, seed: int, init: str | GMM, tol: float, min_iter: int,
         max_iter: int, reg_covar: float, reg_rel: float) -> GMM:
    """EM on validated rows (``work``: made once per data set, shared by the K of a BIC scan)."""
    X, w = work.raw, work.w
    n, d = X.shape
    if max_iter < 1:
        raise PolicyError("max_iter must be >= 1")
    reg = reg_covar + reg_rel * _weighted_var(X, w)
    if isinstance(init, GMM):
        if init.means.shape != (K, d):
            raise PolicyError(f"init GMM has shape {init.means.shape}, expected {(K, d)}")
        priors, means, cov = init.priors, init.means - work.offset, init.covariances
        chol = np.ascontiguousarray(init.cholesky)
    elif init in ("time", "kmeans"):
        resp = (_time_bins_resp(X, w, K) if init == "time"
                else _kmeans_resp(X, w, K, np.random.default_rng(seed))).T
        priors, means, cov, chol, reg = work.m_step_chol(resp * w, reg)
    else:
        raise PolicyError(f"init must be 'time', 'kmeans' or a GMM, got {init!r}")
    wsum = float(w.sum())
    ll_prev = -np.inf
    converged = False
    n_iter = 0
    for n_iter in range(1, max_iter + 1):
        ll, rw = work.e_step(priors, means, chol)
        ll /= wsum
        priors, means, cov, chol, reg = work.m_step_chol(rw, reg)
        if n_iter >= min_iter and abs(ll - ll_prev) < tol:
            converged = True
            break
        ll_prev = ll
    ll_total, _ = work.e_step(priors, means, chol)
    g = GMM(priors, means + work.offset, cov, reg=reg, log_likelihood=ll_total, n_samples=wsum,
            n_iter=n_iter, converged=converged)
    g.__dict__["cholesky"] = chol   # reuse the factor computed in the last M-step
    return g


_FIT_DEFAULTS = {name: p.default for name, p in inspect.signature(fit_gmm).parameters.items()
                 if p.kind is p.KEYWORD_ONLY}


def gmm_bic(g: GMM) -> float:
    """BIC of a fitted GMM on its own (weighted) fit data."""
    return -2.0 * g.log_likelihood + g.n_parameters * math.log(g.n_samples)


def select_by_bic(
    X: np.ndarray,
    w: np.ndarray | None,
    k_range: Iterable[int] = range(1, 11),
    seed: int = 0,
    **fit_kwargs: Any,
) -> GMM:
    """Fit one GMM per K in ``k_range`` and return the one of lowest BIC.

    ``bic_scores`` of the result maps every K tried to its BIC; a K the data cannot support
    (too few points for its size, or a fit that stays degenerate) maps to NaN and is not chosen.
    Raises DegenerateDataError for bad data (NaN, constant column) or if no K can be fitted.
    """
    best: GMM | None = None
    scores: dict[int, float] = {}
    first_error: DegenerateDataError | None = None
    X, w = _validate(X, w, 1)   # NaN, negative weights, constant columns: no K can help
    work = _Work(X, w)
    opts = {**_FIT_DEFAULTS, **fit_kwargs}   # an unknown keyword: TypeError from _fit
    for K in k_range:
        try:
            _check_k(int(K))
            _check_size(len(X), X.shape[1], int(K))
            with one_blas_thread():
                g = _fit(work, int(K), seed, **opts)
        except DegenerateDataError as exc:    # too few points for K, or collapsed components
            scores[int(K)] = float("nan")
            first_error = first_error or exc
            continue
        scores[int(K)] = gmm_bic(g)
        if best is None or scores[int(K)] < scores[best.n_components]:
            best = g
    if best is None:
        raise first_error or DegenerateDataError("k_range is empty")
    best.bic_scores = scores
    return best
