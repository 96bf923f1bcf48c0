"""Skin feature computation of seed 003, Description 1 (drift adjustment + blending with the past).

Input is the *activation* of each kept channel, ``v = 255 - raw`` (ROBOSKIN wire convention:
raw 255 = no touch, lower = more pressure), so that ``v`` grows with contact force as in 003
("response signals that scale with contact force") and the drift estimate is a running minimum.

Description 1, per channel j, with drift window ``h`` (samples), ``a_w`` and ``a_v``::

    v_min^t   = min_{i in [t-h, t]} v^i                        (Step 1)
    delta^t   = (1 - a_w) delta^{t-1} + a_w v_min^t,  delta^0 = 0
    u^t       = v^t - delta^t                                  (drift-adjusted reading)
    f^t       = (1 - a_v) f^{t-1} + a_v u^t,          f^0 = 0  (Step 2, blend with the past)

``f^t`` is the feature vector. ``a_w = 0`` switches drift adjustment off (delta stays 0);
``a_v = 1`` keeps no memory of past readings. The paper's search ranges are h in [5, 15],
a_w in [0, 1], a_v in [0.0001, 1]. The paper blends "v", which tpc_algorithm.md reads as the
drift-adjusted reading; we follow that reading (``u`` is not clipped at 0, as in the paper).

Two implementations that give identical results: :class:`FeatureState` (streaming, one frame per
call, for the 10 Hz loop) and :func:`compute_features` (a whole recording at once, for training
and the cross-validated parameter search; the running minimum is
``scipy.ndimage.minimum_filter1d`` and both IIR recursions are ``scipy.signal.lfilter``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import minimum_filter1d
from scipy.signal import lfilter

RAW_NO_TOUCH = 255
"""ROBOSKIN raw value of an untouched taxel (wire convention)."""


@dataclass(frozen=True)
class FeatureParams:
    """Parameters of Description 1: ``h`` drift window (samples, >= 0), ``a_w`` in [0, 1],
    ``a_v`` in (0, 1]."""

    h: int = 10
    a_w: float = 0.1
    a_v: float = 0.5

    def __post_init__(self) -> None:
        if int(self.h) != self.h or self.h < 0:
            raise ValueError(f"drift window h must be a non-negative integer, got {self.h!r}")
        if not 0.0 <= self.a_w <= 1.0:
            raise ValueError(f"a_w must be in [0, 1], got {self.a_w!r}")
        if not 0.0 < self.a_v <= 1.0:
            raise ValueError(f"a_v must be in (0, 1], got {self.a_v!r}")


def activation(raw: np.ndarray) -> np.ndarray:
    """Activation ``255 - raw`` as float64 (0 = untouched, up to 255 = full scale)."""
    return RAW_NO_TOUCH - np.asarray(raw, dtype=np.float64)


def causal_min(v: np.ndarray, h: int) -> np.ndarray:
    """``out[t] = min(v[max(0, t-h) .. t])`` along axis 0 (a window of h+1 samples)."""
    v = np.asarray(v, dtype=np.float64)
    if h == 0 or len(v) == 0:
        return v.copy()
    size = h + 1
    # minimum_filter1d centres the window at t + origin; shift it so that it ends at t.
    # mode "nearest" pads the start with v[0], which is inside every early window anyway.
    return minimum_filter1d(v, size=size, axis=0, mode="nearest", origin=(size - 1) // 2)


def compute_features(v: np.ndarray, params: FeatureParams) -> np.ndarray:
    """Features of one contiguous recording.

    ``v``: (T, N) activations (see :func:`activation`), in time order, one row per skin frame.
    Returns (T, N) float64 features; the state starts at delta = 0, f = 0 (as
    :class:`FeatureState`).
    """
    v = np.asarray(v, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"expected (T, N) activations, got shape {v.shape}")
    if len(v) == 0:
        return v.copy()
    if params.a_w > 0.0:
        vmin = causal_min(v, params.h)
        delta = lfilter([params.a_w], [1.0, -(1.0 - params.a_w)], vmin, axis=0)
        u = v - delta
    else:
        u = v
    if params.a_v >= 1.0:
        return np.array(u, dtype=np.float64, copy=True)
    return lfilter([params.a_v], [1.0, -(1.0 - params.a_v)], u, axis=0)


class FeatureState:
    """Streaming Description 1 for ``n`` channels: :meth:`step` takes one activation vector."""

    def __init__(self, n: int, params: FeatureParams) -> None:
        self.n = int(n)
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Forget the past (delta = 0, f = 0, empty drift window)."""
        self._ring = np.full((self.params.h + 1, self.n), np.inf)
        self._k = 0
        self._delta = np.zeros(self.n)
        self._f = np.zeros(self.n)

    def step(self, v: np.ndarray) -> np.ndarray:
        """Feed one (n,) activation vector; returns the (n,) feature vector (a fresh array)."""
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (self.n,):
            raise ValueError(f"expected ({self.n},) activations, got shape {v.shape}")
        p = self.params
        if p.a_w > 0.0:
            self._ring[self._k] = v
            self._k = (self._k + 1) % len(self._ring)
            vmin = self._ring.min(axis=0)
            self._delta = (1.0 - p.a_w) * self._delta + p.a_w * vmin
            u = v - self._delta
        else:
            u = v
        self._f = (1.0 - p.a_v) * self._f + p.a_v * u
        return self._f.copy()
