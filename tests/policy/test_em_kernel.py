"""The compiled E- and M-step pieces of the weighted EM agree with the plain numpy formulas.

:mod:`tpc_hw.policy.em_kernel` replaces numpy's ``inv``/``cholesky`` and a dozen small array
operations per EM iteration; a fit is only as right as these: the coefficients that make the
E-step's GEMM give ``log(pi_k N(x | mu_k, S_k))``, the log-sum-exp and responsibilities, and
the M-step's parameters with their Cholesky factor (and the refusal of a covariance that is not
positive definite, which makes the fit raise its regulariser).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import multivariate_normal

from tpc_hw.policy import gmm
from tpc_hw.policy.em_kernel import e_coefficients, m_parameters, responsibilities


def _random_mixture(rng: np.random.Generator, k: int, d: int):
    a = rng.normal(size=(k, d, d))
    cov = a @ a.transpose(0, 2, 1) + 0.5 * np.eye(d)
    priors = rng.uniform(0.5, 1.5, k)
    return priors / priors.sum(), rng.normal(size=(k, d)), cov


def test_e_step_coefficients_give_the_log_joint_density() -> None:
    rng = np.random.default_rng(3)
    k, d, n = 4, 5, 60
    priors, means, cov = _random_mixture(rng, k, d)
    X = rng.normal(size=(n, d))
    work = gmm._Work(X, np.ones(n))
    coef = np.empty((k, work.Z.shape[1]))
    e_coefficients(priors, means, np.linalg.cholesky(cov), work.iu[0], work.iu[1], work.quad,
                   coef)
    got = coef @ work.ZT                                     # (K, N) on centred rows
    want = np.array([np.log(priors[j]) + multivariate_normal(means[j], cov[j]).logpdf(work.X)
                     for j in range(k)])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_responsibilities_are_the_numpy_log_sum_exp() -> None:
    rng = np.random.default_rng(4)
    lj = rng.normal(0.0, 400.0, (6, 50))   # many entries far below the max: exp underflows
    lj[:, 0] = -1e6                         # a row far from every component
    w = rng.uniform(0.0, 2.0, 50)
    m = lj.max(axis=0)
    e = np.zeros_like(lj)
    np.exp(lj - m, out=e, where=lj - m > -746.0)
    s = e.sum(axis=0)
    lse = np.empty(50)
    out = lj.copy()
    responsibilities(out, w, lse)
    np.testing.assert_allclose(lse, m + np.log(s), rtol=1e-14)
    np.testing.assert_allclose(out, e * (w / s), rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(out.sum(axis=0), w, rtol=1e-12)


def test_m_step_parameters_and_cholesky_match_numpy() -> None:
    rng = np.random.default_rng(5)
    k, d, n = 3, 8, 200
    X = rng.normal(size=(n, d)) @ rng.normal(size=(d, d))
    w = rng.uniform(0.2, 1.0, n)
    work = gmm._Work(X, w)
    rw = rng.dirichlet(np.ones(k), n).T * w                  # (K, N) weighted responsibilities
    reg = np.full(d, 1e-6)
    priors, means, cov, chol, used = work.m_step_chol(rw, reg)
    nk = rw.sum(axis=1)
    want_means = rw @ work.X / nk[:, None]
    want_cov = np.array([(rw[j][:, None] * (work.X - want_means[j])).T @ (work.X - want_means[j])
                         / nk[j] + np.diag(reg) for j in range(k)])
    np.testing.assert_allclose(priors, nk / nk.sum(), rtol=1e-12)
    np.testing.assert_allclose(means, want_means, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cov, want_cov, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(chol, np.linalg.cholesky(want_cov), rtol=1e-8, atol=1e-12)
    assert np.array_equal(used, reg)


def test_m_parameters_refuses_a_covariance_that_is_not_positive_definite() -> None:
    d = 2
    work = gmm._Work(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]), np.ones(4))
    rw = np.ones((1, 4))
    mom = rw @ work.Z                      # collinear rows: a singular covariance
    out = [np.empty(1), np.empty((1, d)), np.empty((1, d, d)), np.empty((1, d, d))]
    assert not m_parameters(mom, work.unpack, np.zeros(d), 0.0, *out)
    assert m_parameters(mom, work.unpack, np.full(d, 1e-3), 0.0, *out)
    # the fit raises reg instead (tenfold from the floor) and succeeds
    *_, reg = work.m_step_chol(rw, np.zeros(d))
    assert np.all(reg > 0)
