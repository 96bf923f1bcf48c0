"""Gaussian mixture regression (002 Sec 2.2.1): the pose mean and covariance given time tau.

Input is column 0 (tau, s), output columns 1..7 (x, y, z in m, qw, qx, qy, qz), all in the
policy's frame. Per component k (precomputed once per GMM, see :class:`Conditioner`):

    mu_hat_k(tau) = mu_phi,k + S_phitau,k / S_tautau,k (tau - mu_tau,k)
    S_hat_k       = S_phiphi,k - S_phitau,k S_tauphi,k / S_tautau,k
    beta_k(tau)   = pi_k N(tau; mu_tau,k, S_tautau,k) / sum_i pi_i N(tau; mu_tau,i, S_tautau,i)

(002 prints the denominator without pi_i: a typo, the responsibilities must sum to 1.)
mu_hat = sum_k beta_k mu_hat_k; the quaternion part of mu_hat is renormalised to unit length
(the covariance is left as the linear model gives it).

Covariance, two forms:
- ``"mixture"`` (default): the exact covariance of the conditional mixture,
  sum_k beta_k (S_hat_k + (mu_hat_k - mu_hat)(mu_hat_k - mu_hat)^T); this is what gmr's
  ``condition(...).to_mvn()`` returns. It is evaluated as second moments about a fixed centre
  (the prior-weighted output mean, so |mu_hat_k - centre| ~ 0.1) minus the outer product of
  the mean: one GEMV per step, and the cancellation costs ~1e-17 absolute, far below the EM
  regulariser (1e-6); tests check it against the centred form.
- ``"paper"``: sum_k beta_k^2 S_hat_k as printed in 002 Sec 2.2.1 (Calinon's GMR).

Why not gmr: gmr computes the covariance only by conditioning one input at a time, ~0.5 ms per
step, half of a 1 kHz period. Here all per-component terms are precomputed at fit time and a
step is a handful of K-sized numpy operations.
"""

from __future__ import annotations

import math

import numpy as np

from tpc_hw.policy.errors import PolicyError
from tpc_hw.policy.gmm import GMM

COVARIANCE_FORMS = ("mixture", "paper")


class Conditioner:
    """GMR of column 0 onto columns 1..D-1 of a GMM, with all per-component terms precomputed.

    Attributes (K components, M = D - 1 outputs): ``mu_in`` (K,), ``half_prec`` (K,)
    = 1 / (2 S_tautau,k), ``log_c`` (K,) = log pi_k - 0.5 log(2 pi S_tautau,k), ``gain`` (K, M)
    = S_phitau,k / S_tautau,k, ``mu_out`` (K, M), ``cond_cov`` (K, M, M) the Schur complements.
    """

    def __init__(self, gmm: GMM) -> None:
        S = gmm.covariances
        var_in = S[:, 0, 0]
        self.n_out = gmm.n_features - 1
        self.mu_in = np.ascontiguousarray(gmm.means[:, 0])
        self.half_prec = 0.5 / var_in
        with np.errstate(divide="ignore"):
            self.log_c = np.log(gmm.priors) - 0.5 * np.log(2.0 * math.pi * var_in)
        self.gain = np.ascontiguousarray(S[:, 1:, 0] / var_in[:, None])
        self.mu_out = np.ascontiguousarray(gmm.means[:, 1:])
        self.cond_cov = S[:, 1:, 1:] - self.gain[:, :, None] * S[:, None, 0, 1:]
        self.cond_cov = 0.5 * (self.cond_cov + self.cond_cov.transpose(0, 2, 1))
        self.cond_cov_flat = np.ascontiguousarray(self.cond_cov.reshape(len(var_in), -1))
        # The quaternion block is columns 3..6 of the output when the output is a 7-D pose.
        self.quat = slice(3, 7) if self.n_out == 7 else None
        # One-GEMV form of the mixture moments. With m_k = a_k + g_k d_k (d_k = tau - mu_tau,k,
        # a_k = mu_phi,k - c centred on the prior-weighted mean c), sum_k beta_k m_k and
        # sum_k beta_k (S_hat_k + m_k m_k^T) are linear in [beta, beta d, beta d^2]:
        #   rows 0..K-1:   [a_k,  S_hat_k + a_k a_k^T]
        #   rows K..2K-1:  [g_k,  a_k g_k^T + g_k a_k^T]
        #   rows 2K..3K-1: [0,    g_k g_k^T]
        # Centring keeps the entries small (|a_k| ~ 0.1), so cov = E[m m^T] + E[S] - mean mean^T
        # loses no more than ~1e-17 absolute, far below the regulariser (1e-6).
        K, M = self.mu_out.shape
        self.centre = self.mu_out.T @ gmm.priors
        ac = self.mu_out - self.centre
        g = self.gain
        outer = lambda u, v: (u[:, :, None] * v[:, None, :]).reshape(K, M * M)  # noqa: E731
        B = np.zeros((3 * K, M + M * M))
        B[:K, :M] = ac
        B[:K, M:] = self.cond_cov_flat + outer(ac, ac)
        B[K:2 * K, :M] = g
        B[K:2 * K, M:] = outer(ac, g) + outer(g, ac)
        B[2 * K:, M:] = outer(g, g)
        self.moments = B
        self._mu_in_f = self.mu_in.tolist()
        self._log_c_f = self.log_c.tolist()
        self._half_prec_f = self.half_prec.tolist()

    def beta(self, tau: float) -> np.ndarray:
        """(K,) responsibilities beta_k(tau)."""
        d = tau - self.mu_in
        lp = self.log_c - self.half_prec * d * d
        h = np.exp(lp - lp.max())
        return h / h.sum()

    def step(self, tau: float, covariance: str = "mixture") -> tuple[np.ndarray, np.ndarray]:
        """Mean (M,) and covariance (M, M) at one tau (s)."""
        M = self.n_out
        if covariance == "paper":
            h = self.beta(tau)
            mean = self.mu_out.T @ h + (self.gain.T * h) @ (tau - self.mu_in)
            cov = ((h * h) @ self.cond_cov_flat).reshape(M, M)
        elif covariance == "mixture":
            # K-sized work in plain Python floats: at K ~ 5 a numpy call costs more than the
            # arithmetic; one GEMV then gives the mean and the second moments together.
            # (lists have K entries by construction: strict=False saves the length checks)
            ds = [tau - m for m in self._mu_in_f]
            lps = [c - p * d * d for c, p, d in zip(self._log_c_f, self._half_prec_f, ds,
                                                    strict=False)]
            top = max(lps)
            hs = [math.exp(lp - top) for lp in lps]
            inv = 1.0 / sum(hs)
            hs = [h * inv for h in hs]
            hd = [h * d for h, d in zip(hs, ds, strict=False)]
            r = np.dot(np.array(hs + hd + [x * d for x, d in zip(hd, ds, strict=False)]),
                       self.moments)
            mc = r[:M]
            cov = r[M:].reshape(M, M)
            cov -= mc[:, None] * mc
            mean = mc + self.centre
        else:
            raise PolicyError(f"covariance must be one of {COVARIANCE_FORMS}, got {covariance!r}")
        if self.quat is not None:
            q = mean[3:7]
            q /= math.sqrt(q @ q)
        return mean, cov

    def batch(self, taus: np.ndarray, covariance: str = "mixture"
              ) -> tuple[np.ndarray, np.ndarray]:
        """Means (T, M) and covariances (T, M, M) at times taus (T,) (s)."""
        taus = np.asarray(taus, dtype=float).reshape(-1)
        M = self.n_out
        d = taus[:, None] - self.mu_in[None, :]                          # (T, K)
        lp = self.log_c - self.half_prec * d * d
        h = np.exp(lp - lp.max(axis=1, keepdims=True))
        h /= h.sum(axis=1, keepdims=True)
        if covariance == "mixture":
            hd = h * d
            r = np.hstack((h, hd, hd * d)) @ self.moments                # (T, M + M*M)
            mc = r[:, :M]
            cov = r[:, M:].reshape(-1, M, M) - mc[:, :, None] * mc[:, None, :]
            mean = mc + self.centre
        elif covariance == "paper":
            mean = h @ self.mu_out + (h * d) @ self.gain
            cov = ((h * h) @ self.cond_cov_flat).reshape(-1, M, M)
        else:
            raise PolicyError(f"covariance must be one of {COVARIANCE_FORMS}, got {covariance!r}")
        if self.quat is not None:
            mean[:, 3:7] /= np.linalg.norm(mean[:, 3:7], axis=1, keepdims=True)
        return mean, cov


def conditioner(gmm: GMM) -> Conditioner:
    """The (cached) :class:`Conditioner` of a GMM. A GMM must not be mutated after first use."""
    c = gmm.__dict__.get("_conditioner")
    if c is None:
        if gmm.n_features < 2:
            raise PolicyError("GMR needs a GMM over at least 2 columns (tau + outputs)")
        c = Conditioner(gmm)
        gmm.__dict__["_conditioner"] = c
    return c


def gmr(gmm: GMM, tau: float, covariance: str = "mixture") -> tuple[np.ndarray, np.ndarray]:
    """Pose mean mu (7,) [x, y, z m, qw, qx, qy, qz unit] and covariance Sigma (7, 7) at tau (s)."""
    return conditioner(gmm).step(float(tau), covariance)


def gmr_batch(gmm: GMM, taus: np.ndarray, covariance: str = "mixture"
              ) -> tuple[np.ndarray, np.ndarray]:
    """Pose means mu (T, 7) and covariances Sigma (T, 7, 7) at times taus (T,) (s)."""
    return conditioner(gmm).batch(taus, covariance)
