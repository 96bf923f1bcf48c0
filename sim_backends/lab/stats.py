"""Statistics over learning trials (teacher seeds): mean ± sd and a 95 % bootstrap interval.

Every number of the demo's tables is one value per teacher seed; a cell shows the mean over
seeds, the standard deviation (ddof 1) and the percentile bootstrap interval of the mean
(:func:`scipy.stats.bootstrap`, 2000 resamples, a fixed resampling seed so that a report is
reproducible). The percentile method rather than BCa: with 3-5 seeds and often identical
values BCa's acceleration is undefined.

A finding of the papers is a statistic per seed (e.g. success of refined minus success of
4-demonstration policies) and a side of a threshold; it *holds* when the whole interval lies on
that side, and *does not hold* otherwise (too few seeds to tell counts as not holding).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

LEVEL = 0.95
RESAMPLES = 2000
RESAMPLING_SEED = 20260


@dataclass(frozen=True)
class Summary:
    """Mean, sd (ddof 1, 0 for one value) and the bootstrap interval [lo, hi] of n values."""

    mean: float
    sd: float
    lo: float
    hi: float
    n: int

    def cell(self, scale: float = 1.0, digits: int = 1) -> str:
        """``mean ± sd [lo, hi]`` with values multiplied by ``scale`` (100 for percent)."""
        f = f"{{:.{digits}f}}"
        m, s, lo, hi = (f.format(scale * v) for v in (self.mean, self.sd, self.lo, self.hi))
        return f"{m} ± {s} [{lo}, {hi}]"


def summarize(values: Sequence[float]) -> Summary:
    """Summary of per-seed values (at least one, all finite)."""
    a = np.asarray(values, dtype=float).reshape(-1)
    if a.size == 0 or not np.isfinite(a).all():
        raise ValueError(f"need at least one finite value per seed, got {a.tolist()}")
    mean = float(a.mean())
    sd = float(a.std(ddof=1)) if a.size > 1 else 0.0
    lo, hi = bootstrap_interval(a)
    return Summary(mean, sd, lo, hi, int(a.size))


def bootstrap_interval(a: np.ndarray) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the mean of ``a``."""
    if a.size < 2 or float(np.ptp(a)) == 0.0:
        v = float(a.mean())
        return v, v
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # few distinct values: scipy warns, the interval stands
        res = stats.bootstrap(
            (a,),
            np.mean,
            n_resamples=RESAMPLES,
            confidence_level=LEVEL,
            method="percentile",
            rng=np.random.default_rng(RESAMPLING_SEED),
        )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return float(a.min()), float(a.max())
    return lo, hi


@dataclass(frozen=True)
class Finding:
    """One claim of the papers tested on per-seed values: ``statistic`` ``side`` ``threshold``.

    ``side`` is ``">"`` (the interval must lie above the threshold) or ``"<"`` (below);
    ``">="``/``"<="`` accept an interval touching it.
    """

    key: str
    claim: str
    statistic: str
    side: str
    threshold: float
    values: tuple[float, ...]
    scale: float = 100.0
    unit: str = "pp"

    @property
    def summary(self) -> Summary:
        return summarize(self.values)

    @property
    def holds(self) -> bool:
        s = self.summary
        if s.n < 2:
            return False
        t = self.threshold
        return {
            ">": s.lo > t,
            ">=": s.lo >= t,
            "<": s.hi < t,
            "<=": s.hi <= t,
        }[self.side]

    def line(self) -> str:
        s = self.summary
        verdict = "holds" if self.holds else "does not hold"
        cell = s.cell(self.scale, 2 if self.scale == 1.0 else 1)
        unit = f" {self.unit}" if self.unit else ""
        return (
            f"{verdict}: {self.claim} ({self.statistic} = {cell}{unit}, "
            f"needs {self.side} {self.scale * self.threshold:g}; {s.n} seeds)"
        )
