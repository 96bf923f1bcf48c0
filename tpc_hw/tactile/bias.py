"""Prediction bias of seed 003, Description 2: executed labels follow a strong recent trend.

A corrective touch lasts many 10 Hz skin frames, so the movement of a predicted label is executed
``ell`` frames late, and in the meantime the prediction may be replaced by a strong trend::

    weights w (9 classes, w^0 = 1); on predicting class i at step t:
        w_j <- (1 - alpha) w_j  (j != i) ;  w_i <- w_i + alpha          ("paper" update)
    a = argmax w ; b = the runner-up
    if w_a - lambda > w_b and p^{t-ell} != a:  p^{t-ell} <- a
    execute p^{t-ell}

With the paper's update, ``w_i`` grows without bound while one class keeps winning (after a
minute of "null" at 10 Hz and alpha = 0.1, w_null = 61 and it takes ~40 frames of touching before
the touch class can beat the null trend). The option ``update="ema"`` uses
``w_i <- (1 - alpha) w_i + alpha`` instead, which keeps every weight in [0, 1] (consistent with
the paper's ``lambda in [0, 1]``) and reacts within a few frames; it is the default.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

N_CLASSES = 9
"""8 movement classes + null."""


@dataclass(frozen=True)
class BiasParams:
    """``alpha`` blending of the weight update, ``lam`` trend strength, ``ell`` delay (frames)."""

    alpha: float = 0.3
    lam: float = 0.3
    ell: int = 3
    update: Literal["ema", "paper"] = "ema"

    def __post_init__(self) -> None:
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {self.alpha!r}")
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lam must be in [0, 1], got {self.lam!r}")
        if int(self.ell) != self.ell or self.ell < 0:
            raise ValueError(f"ell must be a non-negative integer, got {self.ell!r}")
        if self.update not in ("ema", "paper"):
            raise ValueError(f"update must be 'ema' or 'paper', got {self.update!r}")


class PredictionBias:
    """Streaming Description 2 over labels 0..n_classes-1."""

    def __init__(self, params: BiasParams, n_classes: int = N_CLASSES) -> None:
        self.params = params
        self.n_classes = int(n_classes)
        self.reset()

    def reset(self) -> None:
        self.w = np.ones(self.n_classes)
        self._past: deque[int] = deque()

    def push(self, label: int) -> int | None:
        """Feed the SOM prediction of this frame; returns the label to execute now (the
        prediction of ``ell`` frames ago, possibly replaced by the trend), or None while fewer
        than ``ell + 1`` predictions have been made."""
        i = int(label)
        if not 0 <= i < self.n_classes:
            raise ValueError(f"label {label!r} out of range 0..{self.n_classes - 1}")
        p = self.params
        wi = self.w[i]
        self.w *= 1.0 - p.alpha
        self.w[i] = wi + p.alpha if p.update == "paper" else (1.0 - p.alpha) * wi + p.alpha
        self._past.append(i)
        if len(self._past) <= p.ell:
            return None
        j = self._past.popleft()
        order = np.argsort(self.w)
        a, b = int(order[-1]), int(order[-2])
        if self.w[a] - p.lam > self.w[b] and j != a:
            j = a
        return j

    def run(self, labels: np.ndarray) -> np.ndarray:
        """Biased labels of a whole sequence, aligned with the input: ``out[t]`` is the label
        executed for frame t (known at frame t + ell); the last ``ell`` frames are flushed
        unbiased-by-the-future (the trend as of the final frame)."""
        self.reset()
        labels = np.asarray(labels, dtype=np.int64)
        out = np.empty(len(labels), dtype=np.int64)
        k = 0
        for lab in labels:
            r = self.push(int(lab))
            if r is not None:
                out[k] = r
                k += 1
        # flush: frames still waiting get the same trend test with the final weights
        order = np.argsort(self.w)
        a, b = int(order[-1]), int(order[-2])
        strong = self.w[a] - self.params.lam > self.w[b]
        while self._past:
            j = self._past.popleft()
            out[k] = a if strong else j
            k += 1
        return out
