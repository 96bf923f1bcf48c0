"""Weighted EM: weight semantics, agreement with scikit-learn, BIC, degenerate input."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from tpc_hw.policy.errors import DegenerateDataError
from tpc_hw.policy.gmm import GMM, fit_gmm, select_by_bic

from .conftest import make_demos


@pytest.fixture(scope="module")
def X() -> np.ndarray:
    return np.vstack(make_demos(4, 100, seed=1))


def assert_same_gmm(a: GMM, b: GMM, atol: float = 1e-9) -> None:
    np.testing.assert_allclose(a.priors, b.priors, atol=atol)
    np.testing.assert_allclose(a.means, b.means, atol=atol)
    np.testing.assert_allclose(a.covariances, b.covariances, atol=atol)


def test_zero_weight_is_the_point_removed(X):
    rng = np.random.default_rng(0)
    w = np.ones(len(X))
    drop = rng.choice(len(X), 60, replace=False)
    w[drop] = 0.0
    # extreme outliers with weight 0 must not even influence the initialisation
    Xo = X.copy()
    Xo[drop, 1:4] += 5.0
    Xo[drop[0], 0] = 50.0
    a = fit_gmm(Xo, w, 4, max_iter=30, tol=0.0)
    b = fit_gmm(np.delete(X, drop, axis=0), None, 4, max_iter=30, tol=0.0)
    assert_same_gmm(a, b)
    assert a.log_likelihood == pytest.approx(b.log_likelihood, rel=1e-12)


def test_integer_weight_is_the_point_duplicated(X):
    w = np.random.default_rng(1).integers(1, 4, len(X)).astype(float)
    a = fit_gmm(X, w, 5, max_iter=40, tol=0.0)
    b = fit_gmm(np.repeat(X, w.astype(int), axis=0), None, 5, max_iter=40, tol=0.0)
    assert_same_gmm(a, b)
    assert a.log_likelihood == pytest.approx(b.log_likelihood, rel=1e-10)
    assert a.bic_scores == {} and a.n_samples == w.sum()


def test_weights_matter_and_their_scale_does_not(X):
    w = np.where(X[:, 0] > 0.5, 3.0, 0.2)
    a = fit_gmm(X, w, 3, max_iter=30, tol=0.0)
    b = fit_gmm(X, 7.5 * w, 3, max_iter=30, tol=0.0)
    assert_same_gmm(a, b, atol=1e-8)
    c = fit_gmm(X, None, 3, max_iter=30, tol=0.0)
    assert np.abs(a.means - c.means).max() > 1e-3


def test_unit_weights_agree_with_scikit_learn_from_the_same_init(X):
    from sklearn.mixture import GaussianMixture

    K = 4
    start = fit_gmm(X, None, K, max_iter=1)          # time-bin init, one EM step
    ours = fit_gmm(X, np.ones(len(X)), K, init=start, max_iter=25, tol=0.0)
    sk = GaussianMixture(K, covariance_type="full", reg_covar=1e-6, max_iter=25, tol=0.0,
                         weights_init=start.priors, means_init=start.means,
                         precisions_init=np.linalg.inv(start.covariances), random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # ConvergenceWarning: tol=0 on purpose
        sk.fit(X)
    np.testing.assert_allclose(ours.priors, sk.weights_, atol=1e-9)
    np.testing.assert_allclose(ours.means, sk.means_, atol=1e-9)
    np.testing.assert_allclose(ours.covariances, sk.covariances_, rtol=1e-6, atol=1e-12)
    assert ours.score(X) == pytest.approx(sk.score(X), abs=1e-8)
    assert ours.bic(X) == pytest.approx(sk.bic(X), abs=1e-5)


def test_em_converges_on_the_likelihood_and_is_deterministic(X):
    g = fit_gmm(X, None, 5)
    assert g.converged and 5 <= g.n_iter < 200
    one_more = fit_gmm(X, None, 5, init=g, max_iter=1)
    gain = (one_more.log_likelihood - g.log_likelihood) / len(X)
    assert -1e-12 <= gain < 1e-4                  # EM never goes down; it stopped on a plateau
    longer = fit_gmm(X, None, 5, init=g, max_iter=20, tol=0.0)
    assert longer.log_likelihood >= one_more.log_likelihood - 1e-9
    assert_same_gmm(fit_gmm(X, None, 5), g, atol=0.0)
    k1 = fit_gmm(X, None, 5, seed=3, init="kmeans")
    k2 = fit_gmm(X, None, 5, seed=3, init="kmeans")
    assert_same_gmm(k1, k2, atol=0.0)
    assert k1.converged and abs(k1.score(X) - g.score(X)) < 1.0


def test_quaternion_block_is_regularised(X):
    g = fit_gmm(X, None, 6)
    q_eig = np.linalg.eigvalsh(g.covariances[:, 4:, 4:])
    # the radial direction of a unit quaternion has ~no variance; reg_covar holds it at 1e-6
    assert q_eig.min() >= 0.99e-6
    assert np.all(np.linalg.eigvalsh(g.covariances) > 0)


def test_bic_selects_the_true_number_of_components():
    rng = np.random.default_rng(4)
    centres = np.array([[0.0, 0, 0], [3.0, 0, 1], [0.0, 4, -2]])
    X = np.vstack([c + 0.3 * rng.standard_normal((150, 3)) for c in centres])
    X = X[np.argsort(X[:, 0])]
    best = select_by_bic(X, None, range(1, 7), init="kmeans", seed=1)
    assert best.n_components == 3
    assert sorted(best.bic_scores) == [1, 2, 3, 4, 5, 6]
    assert best.bic_scores[3] == min(best.bic_scores.values())


def test_bic_sweep_skips_sizes_the_data_cannot_support(X):
    small = X[::20][:12]                                # 12 points, D = 8
    best = select_by_bic(small, None, range(1, 10))
    assert np.isnan(best.bic_scores[9]) and best.n_components <= 6


@pytest.mark.parametrize("make, msg", [
    (lambda X: (X[:5], None, 2), "too few points"),
    (lambda X: (X, np.r_[np.ones(8), np.zeros(len(X) - 8)], 1), "too few points"),
    (lambda X: (np.where(np.arange(8) == 2, 0.3, X), None, 3), r"column\(s\) \[2\] are constant"),
    (lambda X: (np.where(X[7, 3] == X, np.nan, X), None, 3), "NaN"),
    (lambda X: (X, -np.ones(len(X)), 3), ">= 0"),
])
def test_degenerate_input_gives_a_clear_error(X, make, msg):
    Xb, w, K = make(X)
    with pytest.raises(DegenerateDataError, match=msg):
        fit_gmm(Xb, w, K)


def test_bic_sweep_reports_bad_data_instead_of_skipping_it(X):
    bad = X.copy()
    bad[3, 5] = np.nan
    with pytest.raises(DegenerateDataError, match="NaN"):
        select_by_bic(bad, None, range(1, 4))


def test_singular_covariances_raise_the_regulariser_instead_of_failing(X):
    Xs = X.copy()
    Xs[:, 3] = Xs[:, 1] - 2.0 * Xs[:, 2]            # an exactly collinear column
    g = fit_gmm(Xs, None, 3, reg_covar=0.0)
    assert np.all(g.reg > 0)               # reg started at 0: only the retry can have raised it
    assert np.all(np.linalg.eigvalsh(g.covariances) > 0)
    assert np.all(np.isfinite(g.log_prob(Xs)))
