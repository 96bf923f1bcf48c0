"""iCub skinManager drift compensation (``icub-main/src/modules/skinManager``), vectorised.

Input: raw taxel bytes (wire convention, lower = more pressure). Output: compensated pressure,
float >= 0, 0 = no touch, on the 0..255 scale. Reference ``roboskin_can.md`` §5:

* calibration: per taxel ``x = 255 - raw`` (or ``raw`` with ``zero_up_raw_data``) is summed and
  histogrammed; ``baseline = mean``, ``threshold = p95 - mean`` floored to ``MIN_TOUCH_THR``;
* each step: ``d = min(255, x - baseline)``, ``touch = d > thr + add_threshold``, optional
  exponential smoothing ``d = (1-a) d + a d_old``, output ``max(0, d)`` (or 100/0 with
  binarization); the baseline follows the *unfiltered* ``d`` with gain
  ``(contact_gain if touch else gain) * 0.02 / thr`` per step.

Written here because skinManager is C++ inside a YARP module, with no Python equivalent.
"""

from __future__ import annotations

import numpy as np

from tpc_hw.drivers.roboskin.config import CompensationConfig

MAX_SKIN = 255
MIN_TOUCH_THR = 1.0
BIN_TOUCH = 100.0
BIN_NO_TOUCH = 0.0
GAIN_SCALE = 0.02
CDF_LEVEL = 0.95


class DriftCompensator:
    """skinManager's compensator for ``n`` taxels."""

    def __init__(self, n: int, params: CompensationConfig | None = None) -> None:
        self.n = n
        self.params = params or CompensationConfig()
        self.baseline = np.zeros(n)
        self.initial_baseline = np.zeros(n)
        self.threshold = np.full(n, MIN_TOUCH_THR)
        self._d_old = np.zeros(n)
        self._sum = np.zeros(n)
        self._hist = np.zeros((n, MAX_SKIN + 1), dtype=np.int64)
        self._count = np.zeros(n, dtype=np.int64)
        self.calibrated = False
        self.calibration_error = ""
        self.warned = np.zeros(n, dtype=bool)

    def _x(self, raw: np.ndarray) -> np.ndarray:
        raw = raw.astype(np.float64)
        return raw if self.params.zero_up_raw_data else MAX_SKIN - raw

    # -- calibration -------------------------------------------------------------------------
    def start_calibration(self) -> None:
        self._sum[:] = 0.0
        self._hist[:] = 0
        self._count[:] = 0

    def add_calibration_sample(self, raw: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Add one sample of the taxels in ``mask`` (default all: taxels never received yet
        must be left out, their bytes mean nothing)."""
        x = self._x(raw)
        m = np.ones(self.n, dtype=bool) if mask is None else mask
        self._sum[m] += x[m]
        xi = np.clip(x[m], 0, MAX_SKIN).astype(np.int64)
        self._hist[np.flatnonzero(m), xi] += 1
        self._count[m] += 1

    def finish_calibration(self) -> bool:
        """Compute baselines and thresholds; False (and ``calibration_error``) if it failed."""
        have = self._count > 0
        if not have.any():
            self.calibration_error = "no calibration samples"
            return False
        n = np.maximum(self._count, 1)
        self.baseline = np.where(have, self._sum / n, self.baseline)
        cdf = np.cumsum(self._hist, axis=1)
        above = cdf > CDF_LEVEL * n[:, None]
        p95 = np.argmax(above, axis=1).astype(np.float64)
        thr = np.maximum(p95 - self.baseline, MIN_TOUCH_THR)
        self.threshold = np.where(have, thr, self.threshold)
        self.initial_baseline = self.baseline.copy()
        self._d_old = self.baseline.copy()  # as skinManager: compensatedDataOld = baselines
        self.calibrated = True
        self.calibration_error = ""
        if np.all(self.baseline >= MAX_SKIN) or np.all(self.threshold == 0):
            self.calibration_error = "skin part looks broken (all baselines 255 or thresholds 0)"
        return True

    def seed(self, raw: np.ndarray, index: slice | np.ndarray | None = None) -> None:
        """Provisional baseline of some taxels from one sample (their first reading, before
        the first calibration finishes)."""
        idx = slice(None) if index is None else index
        self.baseline[idx] = self._x(raw)[idx]
        self.initial_baseline[idx] = self.baseline[idx]
        self.threshold[idx] = MIN_TOUCH_THR
        self._d_old[idx] = 0.0

    # -- compensation ------------------------------------------------------------------------
    def step(self, raw: np.ndarray) -> np.ndarray:
        """One compensation cycle: compensated pressure (n,), >= 0; updates the baselines."""
        p = self.params
        x = self._x(raw)
        d = np.minimum(MAX_SKIN, x - self.baseline)
        thr = self.threshold + p.add_threshold
        touch = d > thr
        if p.smooth_filter:
            a = min(p.smooth_factor, 0.99)
            filt = (1.0 - a) * d + a * self._d_old
            self._d_old = filt
        else:
            filt = d
        touch_f = filt > thr
        if p.binarization:
            out = np.where(touch_f, BIN_TOUCH, BIN_NO_TOUCH)
        else:
            out = np.maximum(0.0, filt)
        gain = np.where(touch, p.contact_compensation_gain, p.compensation_gain) * GAIN_SCALE
        self.baseline = self.baseline + gain * d / self.threshold
        lo, hi = p.min_baseline, MAX_SKIN - p.min_baseline
        self.warned |= (self.baseline < lo) | (self.baseline > hi)
        return out

    @property
    def compensation(self) -> np.ndarray:
        """Drift so far: ``baseline - initial_baseline`` (skinManager's monitor output)."""
        return self.baseline - self.initial_baseline
