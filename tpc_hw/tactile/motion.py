"""Features over a touch's time course: where the contact is and how it has moved since it began.

Why (an extension of seed 003, Description 1): 003 notes that up/down/in/out "might be inferred
from the contact normal and thus a single contact position, while others (front, back, roll
out, roll in) require information from a sequence of contact positions". Description 1 encodes
that sequence only through the blended per-channel memory; with folds by whole touch (no frame
of a touch in both training and test) that memory does not generalise to touches at new places,
and the slide classes fall to about chance (issue 13). Here the sequence is made explicit, using
the positions of the taxels (the skin's ``layout``, forearm frame, m), per frame:

* the contact centroid (activation-weighted mean of the pressed taxels), as the direction round
  the forearm axis (``cos phi``, ``sin phi``, phi the angle of the centroid about the x axis);
* the centroid's displacement since the contact began, along the forearm axis (``dx``, m) and
  round it (``ds = r * dphi``, m of arc);
* the centroid's velocity over the last frame (the same two components, m per frame),
  optionally blended with the past (``a_m`` < 1; the default 1 keeps the last step only).

All zero while there is no contact. A taxel is pressed when its activation exceeds its rest
level by ``threshold`` counts; the rest level follows the activation while the taxel is not
pressed (rate ``a_rest``), starting at the first frame. Features are scaled by ``gain`` (counts
per m and per unit direction) so that they weigh in the SOM's Euclidean distance against the
0..255 counts of the per-channel features. The defaults (400 per unit direction, 2 counts per
0.1 mm of displacement, 12 counts per 0.1 mm per frame of velocity, no velocity blending) are
ours, not 003's: picked by touch-fold cross validation on scripted sim sessions (seeds 1, 5,
11; balanced accuracy by whole touch 89-92 %, slide classes 84-88 %; equal gains of 200 and
2 per 0.1 mm gave 82-86 % and 75-82 %). ``train`` / ``search`` take other
:class:`MotionParams` for a real rig.

Written by hand: no library computes a causal, streaming contact centroid on a skin layout;
it is a few lines of numpy. :class:`MotionState` (streaming, one frame) is the only
implementation; :func:`motion_features` runs it over a recording, so both are the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_MOTION = 6
"""Motion features per frame: cos phi, sin phi, dx, ds, vx, vs."""


@dataclass(frozen=True)
class MotionParams:
    """``threshold`` (counts) above rest for a pressed taxel; ``min_taxels`` pressed taxels for
    a contact; ``a_rest`` rest-level tracking rate; ``a_m`` velocity blending; ``gain_dir``
    (counts per unit of cos/sin), ``gain_m`` (counts per m of displacement) and ``gain_v``
    (counts per m per frame of velocity) scale the features."""

    threshold: float = 12.0
    min_taxels: int = 1
    a_rest: float = 0.05
    a_m: float = 1.0
    gain_dir: float = 400.0
    gain_m: float = 20000.0
    gain_v: float | None = 120000.0
    """Gain of the velocity features (counts per m per frame); None: ``gain_m``."""

    def __post_init__(self) -> None:
        if self.threshold <= 0 or self.min_taxels < 1:
            raise ValueError("threshold must be > 0 and min_taxels >= 1")
        if not (0.0 <= self.a_rest <= 1.0 and 0.0 < self.a_m <= 1.0):
            raise ValueError("a_rest must be in [0, 1] and a_m in (0, 1]")
        if self.gain_dir < 0 or self.gain_m < 0 or (self.gain_v or 0.0) < 0:
            raise ValueError("gains must be >= 0")


class MotionState:
    """Streaming motion features of ``layout`` (n, 3) m taxels: :meth:`step` takes one
    (n,) activation vector (``255 - raw``) and returns the (6,) features."""

    def __init__(self, layout: np.ndarray, params: MotionParams = MotionParams()) -> None:
        P = np.asarray(layout, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
            raise ValueError(f"layout must be finite (n, 3) positions, got shape {P.shape}")
        self.params = params
        self.x = P[:, 0].copy()
        yz = P[:, 1:]
        self.radius = float(np.median(np.hypot(yz[:, 0], yz[:, 1]))) if len(P) else 0.0
        ang = np.arctan2(yz[:, 1], yz[:, 0])
        self.cos, self.sin = np.cos(ang), np.sin(ang)
        self.n = len(P)
        self.reset()

    def reset(self) -> None:
        self._rest: np.ndarray | None = None
        self._start: tuple[float, float] | None = None  # (x0, phi0) at contact start
        self._prev: tuple[float, float] | None = None
        self._vel = np.zeros(2)

    def step(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (self.n,):
            raise ValueError(f"expected ({self.n},) activations, got shape {v.shape}")
        p = self.params
        if self._rest is None:
            self._rest = v.copy()
        q = v - self._rest - p.threshold
        pressed = q > 0.0
        self._rest = np.where(pressed, self._rest, self._rest + p.a_rest * (v - self._rest))
        out = np.zeros(N_MOTION)
        if int(pressed.sum()) < p.min_taxels:
            self._start = self._prev = None
            self._vel[:] = 0.0
            return out
        w = np.where(pressed, q, 0.0)
        w /= w.sum()
        x = float(w @ self.x)
        c, s = float(w @ self.cos), float(w @ self.sin)
        phi = float(np.arctan2(s, c))
        if self._start is None:
            self._start = self._prev = (x, phi)
        x0, phi0 = self._start
        xp, phip = self._prev
        disp = np.array([x - x0, self.radius * _wrap(phi - phi0)])
        step = np.array([x - xp, self.radius * _wrap(phi - phip)])
        self._vel = (1.0 - p.a_m) * self._vel + p.a_m * step
        self._prev = (x, phi)
        out[0], out[1] = p.gain_dir * np.cos(phi), p.gain_dir * np.sin(phi)
        out[2:4] = p.gain_m * disp
        out[4:6] = (p.gain_m if p.gain_v is None else p.gain_v) * self._vel
        return out


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


def motion_features(v: np.ndarray, layout: np.ndarray,
                    params: MotionParams = MotionParams()) -> np.ndarray:
    """(T, 6) motion features of one contiguous (T, n) activation recording (state starts fresh)."""
    v = np.asarray(v, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"expected (T, n) activations, got shape {v.shape}")
    st = MotionState(layout, params)
    return np.array([st.step(row) for row in v]).reshape(len(v), N_MOTION)
