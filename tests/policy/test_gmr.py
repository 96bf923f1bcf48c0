"""GMR: exact conditioning, mixture moments, batch == single, unit quaternions."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.policy.errors import PolicyError
from tpc_hw.policy.gmm import GMM, fit_gmm
from tpc_hw.policy.gmr import gmr, gmr_batch


def random_gmm(K: int, seed: int = 0) -> GMM:
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(K, 8))
    means[:, 0] = np.linspace(0.1, 0.9, K)
    means[:, 4:] += 2.0                       # keep the quaternion part away from zero
    A = rng.normal(size=(K, 8, 8)) * 0.2
    cov = A @ A.transpose(0, 2, 1) + 0.01 * np.eye(8)
    pri = rng.uniform(0.5, 1.5, K)
    return GMM(pri / pri.sum(), means, cov)


def reference_gmr(g: GMM, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Textbook GMR, one component at a time (unnormalised mean, covariance, betas)."""
    K = g.n_components
    ms, cs, lw = [], [], []
    for k in range(K):
        S, mu = g.covariances[k], g.means[k]
        gain = np.linalg.solve(S[:1, :1], S[:1, 1:]).T           # (7, 1)
        ms.append(mu[1:] + (gain @ [tau - mu[0]]))
        cs.append(S[1:, 1:] - gain @ S[:1, 1:])
        lw.append(np.log(g.priors[k]) - 0.5 * np.log(2 * np.pi * S[0, 0])
                  - 0.5 * (tau - mu[0]) ** 2 / S[0, 0])
    beta = np.exp(np.array(lw) - max(lw))
    beta /= beta.sum()
    mean = sum(b * m for b, m in zip(beta, ms, strict=True))
    cov = sum(b * (c + np.outer(m - mean, m - mean)) for b, m, c in zip(beta, ms, cs, strict=True))
    return mean, cov, beta


def test_single_component_is_the_exact_gaussian_conditional():
    g = random_gmm(1)
    mu, S = g.means[0], g.covariances[0]
    tau = 0.73
    mean, cov = gmr(g, tau)
    exp_mean = mu[1:] + S[1:, 0] / S[0, 0] * (tau - mu[0])
    exp_cov = S[1:, 1:] - np.outer(S[1:, 0], S[0, 1:]) / S[0, 0]
    np.testing.assert_allclose(cov, exp_cov, atol=1e-12)
    q = exp_mean[3:] / np.linalg.norm(exp_mean[3:])
    np.testing.assert_allclose(mean, np.r_[exp_mean[:3], q], atol=1e-12)


@pytest.mark.parametrize("tau", [-0.5, 0.0, 0.31, 0.5, 1.0, 3.0])
def test_mixture_moments_match_the_reference(tau):
    g = random_gmm(5, seed=2)
    mean, cov = gmr(g, tau)
    ref_mean, ref_cov, _ = reference_gmr(g, tau)
    np.testing.assert_allclose(mean[:3], ref_mean[:3], atol=1e-10)
    np.testing.assert_allclose(mean[3:], ref_mean[3:] / np.linalg.norm(ref_mean[3:]), atol=1e-10)
    np.testing.assert_allclose(cov, ref_cov, atol=1e-10)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_paper_covariance_is_sum_of_squared_betas_times_conditionals():
    g = random_gmm(4, seed=5)
    _, _, beta = reference_gmr(g, 0.4)
    cond = [g.covariances[k][1:, 1:] - np.outer(g.covariances[k][1:, 0], g.covariances[k][0, 1:])
            / g.covariances[k][0, 0] for k in range(4)]
    _, cov = gmr(g, 0.4, covariance="paper")
    np.testing.assert_allclose(cov, sum(b * b * c for b, c in zip(beta, cond, strict=True)),
                               atol=1e-12)
    with pytest.raises(PolicyError):
        gmr(g, 0.4, covariance="bogus")


@pytest.mark.parametrize("form", ["mixture", "paper"])
def test_batch_equals_single_steps(form, dataset):
    g = fit_gmm(dataset.points, dataset.weights, 5)
    taus = np.linspace(-0.1, 1.1, 37)
    means, covs = gmr_batch(g, taus, covariance=form)
    assert means.shape == (37, 7) and covs.shape == (37, 7, 7)
    for i in (0, 9, 18, 36):
        m, c = gmr(g, taus[i], covariance=form)
        np.testing.assert_allclose(means[i], m, atol=1e-13)
        np.testing.assert_allclose(covs[i], c, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(means[:, 3:], axis=1), 1.0, atol=1e-14)


def test_regression_follows_the_demonstrations(dataset):
    g = fit_gmm(dataset.points, dataset.weights, 6)
    rows = dataset.at_tau_index(50)
    mean, cov = gmr(g, float(dataset.points[rows, 0].mean()))
    demo_mean = dataset.points[rows, 1:4].mean(axis=0)
    demo_std = dataset.points[rows, 1:4].std(axis=0)
    assert np.all(np.abs(mean[:3] - demo_mean) < 2 * demo_std + 2e-3)
    assert np.all(np.sqrt(np.diag(cov)[:3]) < 5 * demo_std + 5e-3)
