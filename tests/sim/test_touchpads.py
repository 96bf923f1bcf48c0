"""SimTouchpads: swipes become pixel motion accumulated since the previous read."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.sim_backends.touchpads import SimTouchpads, SimTouchpadsConfig


def _open(clock: SimClock, **cfg: object) -> SimTouchpads:
    pads = SimTouchpads(SimTouchpadsConfig(**cfg), clock=clock, seed=5)  # type: ignore[arg-type]
    pads.open()
    return pads


def _sum_reads(pads: SimTouchpads, clock: SimClock, seconds: float, step: float) -> np.ndarray:
    total = np.zeros((2, 5))
    for _ in range(round(seconds / step)):
        clock.advance_s(step)
        f = pads.read()
        if f.stamp.ok:  # with latency the first reads wait for a first sample (NaN)
            total += [f.du, f.dv]
    return total


@pytest.mark.parametrize("step", [0.01, 0.05, 0.3])
def test_motion_is_the_swipe_integral_whatever_the_read_rate(step: float) -> None:
    clock = SimClock()
    pads = _open(clock)
    pads.swipe(1, 120.0, -40.0, 0.6)
    total = _sum_reads(pads, clock, 0.9, step)
    assert total[0, 1] == pytest.approx(72.0, abs=3.0)
    assert total[1, 1] == pytest.approx(-24.0, abs=3.0)
    assert np.all(total[:, [0, 2, 3, 4]] == 0.0)  # untouched pads report nothing


def test_du_dv_accumulate_since_the_previous_read_only() -> None:
    clock = SimClock()
    pads = _open(clock, noise_px=0.0)
    pads.swipe(0, 100.0, 0.0, 10.0)
    clock.advance_s(0.5)
    assert pads.read().du[0] == pytest.approx(50.0, abs=1.0)
    again = pads.read()  # no time passed: no new report, no motion
    assert again.du[0] == 0.0 and again.contact[0]
    clock.advance_s(0.1)
    assert pads.read().du[0] == pytest.approx(10.0, abs=1.0)


def test_overlapping_swipes_add_and_contact_follows_the_finger() -> None:
    clock = SimClock()
    pads = _open(clock, noise_px=0.0)
    pads.swipe(4, 50.0, 0.0, 0.4)
    pads.swipe(4, 50.0, 20.0, 0.2)
    clock.advance_s(0.2)
    f = pads.read()
    assert f.du[4] == pytest.approx(20.0, abs=1.0) and f.dv[4] == pytest.approx(4.0, abs=1.0)
    clock.advance_s(0.2)
    f = pads.read()
    assert f.du[4] == pytest.approx(10.0, abs=1.0) and f.contact[4]
    clock.advance_s(0.05)
    f = pads.read()
    assert not f.contact.any() and f.du[4] == 0.0


def test_whole_pixel_counts_keep_the_subpixel_remainder() -> None:
    clock = SimClock()
    pads = _open(clock, noise_px=0.0, rate_hz=100.0)
    pads.swipe(2, 30.0, 0.0, 1.0)  # 0.3 px per report
    counts = []
    for _ in range(100):
        clock.advance_s(0.01)
        counts.append(pads.read().du[2])
    assert set(counts) <= {0.0, 1.0}
    assert sum(counts) == pytest.approx(30.0, abs=1.0)


def test_generated_swipes_are_reproducible_from_the_seed() -> None:
    runs = []
    for _ in range(2):
        clock = SimClock()
        pads = _open(clock, auto_swipe_rate_hz=2.0)
        runs.append(_sum_reads(pads, clock, 5.0, 0.02))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.abs(runs[0]).sum() > 50.0  # some swipes happened


def test_dropped_reports_lose_their_motion() -> None:
    clock = SimClock()
    pads = _open(clock, noise_px=0.0, integer_counts=False)
    pads.swipe(3, 0.0, 100.0, 10.0)
    pads.set_faults(pads.faults.__class__(drop_prob=0.5))
    total = _sum_reads(pads, clock, 2.0, 0.01)
    assert pads.dropped > 50
    assert 60.0 < total[1, 3] < 140.0  # about half of the 200 px


def test_latency_delays_the_first_contact() -> None:
    clock = SimClock()
    pads = _open(clock)
    pads.set_faults(pads.faults.__class__(latency_s=0.1))
    pads.swipe(0, 10.0, 0.0, 1.0)
    clock.advance_s(0.05)
    assert not pads.read().contact[0]
    clock.advance_s(0.1)
    assert pads.read().contact[0]


@pytest.mark.parametrize("step", [0.01, 0.03, 0.25])
def test_latency_loses_and_doubles_no_motion(step: float) -> None:
    clock = SimClock()
    pads = _open(clock, noise_px=0.0, integer_counts=False)
    pads.set_faults(pads.faults.__class__(latency_s=0.1))
    pads.swipe(2, 100.0, 0.0, 0.5)
    early = _sum_reads(pads, clock, 0.3, 0.01)
    assert early[0, 2] == pytest.approx(20.0, abs=1e-6)  # only what was sent by t = 0.2 s
    total = early + _sum_reads(pads, clock, 1.0, step)
    assert total[0, 2] == pytest.approx(50.0, abs=1e-6)


@pytest.mark.parametrize("pad", [-1, 5, 1.5])
def test_bad_swipes_are_refused(pad: object) -> None:
    pads = _open(SimClock())
    with pytest.raises(ValueError):
        pads.swipe(pad, 1.0, 1.0, 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        pads.swipe(0, np.nan, 1.0, 1.0)
