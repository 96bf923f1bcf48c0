"""skinManager drift compensation (reference ``roboskin_can.md`` §5) against a direct
per-taxel transcription of the C++ loop."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.drivers.roboskin.compensation import DriftCompensator
from tpc_hw.drivers.roboskin.config import CompensationConfig


def reference_run(cal: np.ndarray, run: np.ndarray, p: CompensationConfig) -> list[list[float]]:
    """skinManager compensator.cpp, one taxel at a time, as plain Python."""
    n = cal.shape[1]
    outs = []
    base, thr, d_old = [], [], []
    for i in range(n):
        xs = [float(r if p.zero_up_raw_data else 255 - r) for r in cal[:, i]]
        b = sum(xs) / len(xs)
        hist = [0] * 256
        for x in xs:
            hist[int(x)] += 1
        cdf, j = 0, 0
        for j in range(256):
            cdf += hist[j]
            if cdf > 0.95 * len(xs):
                break
        base.append(b)
        thr.append(max(j - b, 1.0))
        d_old.append(b)
    for raw in run:
        row = []
        for i in range(n):
            x = float(raw[i] if p.zero_up_raw_data else 255 - raw[i])
            d = min(255.0, x - base[i])
            touch = d > thr[i] + p.add_threshold
            filt = d
            if p.smooth_filter:
                a = min(p.smooth_factor, 0.99)
                filt = (1 - a) * d + a * d_old[i]
                d_old[i] = filt
            touch_f = filt > thr[i] + p.add_threshold
            if p.binarization:
                row.append(100.0 if touch_f else 0.0)
            else:
                row.append(max(0.0, filt))
            g = (p.contact_compensation_gain if touch else p.compensation_gain) * 0.02
            base[i] += g * d / thr[i]
        outs.append(row)
    return outs


@pytest.mark.parametrize(
    "params",
    [
        CompensationConfig(),
        CompensationConfig(smooth_filter=True, smooth_factor=0.5, add_threshold=7,
                           contact_compensation_gain=0.05, binarization=True),
        CompensationConfig(smooth_filter=True, smooth_factor=1.0, zero_up_raw_data=True),
    ],
)
def test_matches_the_skinmanager_loop(params: CompensationConfig) -> None:
    rng = np.random.default_rng(3)
    n = 24
    cal = np.clip(240 + rng.normal(0, 2, (60, n)), 0, 255).astype(np.uint8)
    run = np.clip(240 + rng.normal(0, 2, (200, n)) - np.linspace(0, 15, 200)[:, None], 0, 255)
    run[80:120, :6] -= 60  # a touch on 6 taxels
    run = np.clip(run, 0, 255).astype(np.uint8)
    comp = DriftCompensator(n, params)
    comp.start_calibration()
    for r in cal:
        comp.add_calibration_sample(r)
    assert comp.finish_calibration()
    got = np.array([comp.step(r) for r in run])
    want = np.array(reference_run(cal, run, params))
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_threshold_is_95th_percentile_minus_mean_floored_at_one() -> None:
    comp = DriftCompensator(2)
    comp.start_calibration()
    # taxel 0: x = 10 nineteen times and 30 once; taxel 1: constant
    for k in range(20):
        comp.add_calibration_sample(np.array([245 if k else 225, 240], dtype=np.uint8))
    comp.finish_calibration()
    np.testing.assert_allclose(comp.baseline, [11.0, 15.0])
    np.testing.assert_allclose(comp.threshold, [19.0, 1.0])


def test_baseline_follows_slow_drift_and_freezes_under_touch() -> None:
    comp = DriftCompensator(1)
    comp.start_calibration()
    for _ in range(50):
        comp.add_calibration_sample(np.array([240], dtype=np.uint8))
    comp.finish_calibration()
    raw = 240.0
    for _ in range(3000):  # 60 s at 20 ms, drifting 10 counts
        raw -= 10 / 3000
        out = comp.step(np.array([round(raw)], dtype=np.uint8))
    assert comp.compensation[0] > 7.0
    assert out[0] < 3.0
    base = comp.baseline.copy()
    for _ in range(100):
        out = comp.step(np.array([round(raw) - 60], dtype=np.uint8))
    lag = (255 - round(raw)) - base[0]  # what the baseline had not caught up yet
    assert out[0] == pytest.approx(60 + lag)
    np.testing.assert_array_equal(comp.baseline, base)  # contact gain 0: frozen


def test_taxels_without_samples_keep_their_seed() -> None:
    comp = DriftCompensator(3)
    comp.seed(np.array([240, 240, 200], dtype=np.uint8))
    comp.start_calibration()
    mask = np.array([True, True, False])
    for _ in range(10):
        comp.add_calibration_sample(np.array([230, 240, 0], dtype=np.uint8), mask)
    comp.finish_calibration()
    np.testing.assert_allclose(comp.baseline, [25.0, 15.0, 55.0])
