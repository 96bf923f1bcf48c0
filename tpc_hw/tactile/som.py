"""A 2-D Self-Organizing Map (Kohonen) trained by batch epochs, with labelled nodes (seed 003 §3.3).

Why our own and not MiniSom (which ``bench/tactile.py`` measures beside this one, same data, same
run): MiniSom 2.3.6 trains online (one sample per iteration, a Python loop), finds winners one
sample at a time (``winner()``), and has no classification or labelling of nodes built in
(JustGlowing/minisom#4). The Kohonen *batch* rule below is ~25 lines of numpy: every epoch finds
all best-matching units (BMU) with one GEMM (``|x|^2 - 2 X W^T + |w|^2``) and replaces each node
by the neighbourhood-weighted mean of the data. It trains several times faster than MiniSom's
online loop at equal or better accuracy, is deterministic for a seed, and gives the vectorised
prediction the 10-fold search needs. Measured by ``./run bench tactile`` (same run, 1 BLAS
thread, 2-core machine, sim labelling session 2808 x 270, 12x12 map): training 130 ms vs
MiniSom ``train_random`` (10k) 1263 ms (9.7x) at equal held-out accuracy (0.923 vs 0.927);
10-fold search 1.8 s vs 16.8 s per grid point (9.5x), same best accuracy within 1 point;
one winner 5.6 us vs MiniSom ``winner()`` 60 us. MiniSom stays a bench-only dependency.

Map: ``rows x cols`` nodes on a rectangular grid; node k sits at grid position
(k // cols, k % cols). Neighbourhood: Gaussian in grid distance, width ``sigma`` decaying
geometrically from ``sigma0`` to ``sigma_end`` over ``n_epochs``.

Labelling: each node takes the majority label of the training samples it wins; a node that wins
none takes the label of the nearest (in weight space) node that won some (a better guess than
MiniSom's example fallback to the global majority class, which here would be "null").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SomParams:
    """Map size and batch-training schedule."""

    rows: int = 12
    cols: int = 12
    n_epochs: int = 10
    sigma0: float = 0.0
    """Initial neighbourhood width in grid units; 0 means max(rows, cols) / 2."""
    sigma_end: float = 0.6
    seed: int = 0

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1 or self.rows * self.cols < 2:
            raise ValueError(f"SOM needs at least 2 nodes, got {self.rows}x{self.cols}")
        if self.n_epochs < 1:
            raise ValueError("n_epochs must be >= 1")
        if self.sigma_end <= 0 or self.sigma0 < 0:
            raise ValueError("sigma_end must be > 0 and sigma0 >= 0")


def _grid(rows: int, cols: int) -> np.ndarray:
    r, c = np.divmod(np.arange(rows * cols), cols)
    return np.stack([r, c], axis=1).astype(np.float64)


class BatchSOM:
    """A map: ``weights`` (rows*cols, dim) and ``node_labels`` (rows*cols,) once trained."""

    def __init__(self, params: SomParams, weights: np.ndarray | None = None,
                 node_labels: np.ndarray | None = None) -> None:
        self.params = params
        g = _grid(params.rows, params.cols)
        self._g2 = ((g[:, None, :] - g[None, :, :]) ** 2).sum(-1)  # (M, M) squared grid distance
        self.weights = None if weights is None else np.asarray(weights, dtype=np.float64)
        self._w2 = None if self.weights is None else (self.weights ** 2).sum(1)
        self.node_labels = None if node_labels is None else np.asarray(node_labels, dtype=np.int64)

    @property
    def n_nodes(self) -> int:
        return self.params.rows * self.params.cols

    # -- training ----------------------------------------------------------------------------
    def fit(self, X: np.ndarray) -> BatchSOM:
        """Batch-train on (n, dim) samples; initial nodes are distinct random samples."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or len(X) < 1:
            raise ValueError(f"expected (n, dim) training data, got shape {X.shape}")
        p = self.params
        X32 = X.astype(np.float32)  # float32 GEMMs: twice as fast, ample for a 0..255 signal
        rng = np.random.default_rng(p.seed)
        idx = rng.choice(len(X), size=self.n_nodes, replace=len(X) < self.n_nodes)
        W = X32[idx].copy()
        s0 = p.sigma0 or max(p.rows, p.cols) / 2.0
        s1 = min(p.sigma_end, s0)
        g2 = self._g2.astype(np.float32)
        for e in range(p.n_epochs):
            frac = e / max(1, p.n_epochs - 1)
            sigma = s0 * (s1 / s0) ** frac
            bmu = ((W * W).sum(1)[None, :] - 2.0 * (X32 @ W.T)).argmin(1)
            H = np.exp(g2[bmu] * np.float32(-1.0 / (2.0 * sigma * sigma)))  # (n, M)
            den = H.sum(0)
            ok = den > 1e-12
            W[ok] = (H.T @ X32)[ok] / den[ok, None]
        self.weights = W.astype(np.float64)
        self._w2 = (self.weights ** 2).sum(1)
        return self

    def label_nodes(self, X: np.ndarray, y: np.ndarray, n_classes: int) -> np.ndarray:
        """Majority label per node (ties: lowest class); empty nodes copy the nearest labelled."""
        y = np.asarray(y, dtype=np.int64)
        bmu = self.winners(X)
        counts = np.zeros((self.n_nodes, n_classes))
        np.add.at(counts, (bmu, y), 1.0)
        won = counts.sum(1) > 0
        labels = counts.argmax(1)
        if not won.all() and won.any():
            W = self.weights
            empty = np.flatnonzero(~won)
            full = np.flatnonzero(won)
            d = _sqdist(W[empty], (W[empty] ** 2).sum(1), W[full], self._w2[full])
            labels[empty] = labels[full[d.argmin(1)]]
        self.node_labels = labels
        return labels

    # -- prediction --------------------------------------------------------------------------
    def winners(self, X: np.ndarray) -> np.ndarray:
        """Index of the best-matching node for each row of (n, dim) ``X`` (one GEMM)."""
        if self.weights is None:
            raise RuntimeError("SOM is not trained")
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        return (self._w2[None, :] - 2.0 * (X @ self.weights.T)).argmin(1)

    def winner(self, x: np.ndarray) -> int:
        """Best-matching node of one (dim,) sample."""
        d = self._w2 - 2.0 * (self.weights @ np.asarray(x, dtype=np.float64))
        return int(d.argmin())

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Label of the winning node for each row of ``X``."""
        if self.node_labels is None:
            raise RuntimeError("SOM nodes are not labelled")
        return self.node_labels[self.winners(X)]

    def quantization_error(self, X: np.ndarray) -> float:
        """Mean Euclidean distance of the samples to their winning node."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        d = _sqdist(X, (X ** 2).sum(1), self.weights, self._w2)
        return float(np.sqrt(d.min(1)).mean())


def _sqdist(X: np.ndarray, x2: np.ndarray, W: np.ndarray, w2: np.ndarray) -> np.ndarray:
    return np.maximum(x2[:, None] - 2.0 * (X @ W.T) + w2[None, :], 0.0)

