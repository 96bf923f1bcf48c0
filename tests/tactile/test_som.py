"""The batch SOM: winners, labelling, classification of separable data, determinism."""

from __future__ import annotations

import numpy as np

from tpc_hw.tactile.som import BatchSOM, SomParams


def _blobs(n=600, d=20, k=4, seed=0):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 100, (k, d))
    y = rng.integers(0, k, n)
    return centres[y] + rng.normal(0, 2.0, (n, d)), y


def test_winners_are_the_nearest_nodes():
    X, _ = _blobs()
    m = BatchSOM(SomParams(6, 6, n_epochs=5)).fit(X)
    d = ((X[:, None, :] - m.weights[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(m.winners(X), d.argmin(1))
    assert m.winner(X[3]) == d[3].argmin()


def test_separable_classes_are_classified_on_held_out_data():
    X, y = _blobs(seed=1)
    m = BatchSOM(SomParams(6, 6)).fit(X[:500])
    m.label_nodes(X[:500], y[:500], 4)
    assert (m.predict(X[500:]) == y[500:]).mean() == 1.0


def test_training_reduces_the_quantization_error_and_is_seeded():
    X, _ = _blobs(seed=2)
    one = BatchSOM(SomParams(5, 5, n_epochs=1, seed=3)).fit(X)
    many = BatchSOM(SomParams(5, 5, n_epochs=12, seed=3)).fit(X)
    assert many.quantization_error(X) < one.quantization_error(X)
    again = BatchSOM(SomParams(5, 5, n_epochs=12, seed=3)).fit(X)
    np.testing.assert_array_equal(many.weights, again.weights)


def test_nodes_that_win_nothing_copy_the_nearest_labelled_node():
    X = np.array([[0.0, 0.0], [10.0, 0.0]])
    W = np.array([[0.0, 0.0], [10.0, 0.0], [9.0, 1.0], [50.0, 50.0]])
    m = BatchSOM(SomParams(2, 2), weights=W)
    labels = m.label_nodes(X, np.array([1, 2]), 3)
    assert list(labels[:2]) == [1, 2]
    assert labels[2] == 2  # nearest labelled node is node 1
