"""SimSkin: layout and ids, wire convention, response to touch, drift compensation, dead taxels."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.config import parse_rig
from tpc_hw.errors import ConfigError, DeviceTimeoutError, NotConnectedError
from tpc_hw.sim_backends.skin import N_TAXELS, SimSkin, SimSkinConfig


def _open(clock: SimClock, seed: int = 3, **cfg: object) -> SimSkin:
    skin = SimSkin(SimSkinConfig(**cfg), clock=clock, seed=seed)  # type: ignore[arg-type]
    skin.open()
    return skin


def _good_taxel(skin: SimSkin) -> int:
    """A valid taxel whose whole neighbourhood (2 cm) is valid."""
    for i in np.flatnonzero(skin.valid):
        near = np.linalg.norm(skin.layout - skin.layout[i], axis=1) < 0.02
        if not (skin.dead & near).any() and skin.taxel_ids[i, 2] == 3:
            return int(i)
    raise AssertionError("no clean taxel")


def test_layout_and_ids() -> None:
    skin = SimSkin(SimSkinConfig(radius_m=0.04), clock=SimClock())
    layout, ids = skin.layout, skin.taxel_ids
    assert layout.shape == (N_TAXELS, 3) == (360, 3) and ids.shape == (360, 3)
    np.testing.assert_allclose(np.hypot(layout[:, 1], layout[:, 2]), 0.04, rtol=1e-9)
    assert layout[:, 0].max() <= -0.015 + 1e-9 and layout[:, 0].min() > -0.1  # elbow -> wrist: -x
    assert len({tuple(r) for r in ids}) == 360
    assert set(ids[:, 0]) == {8, 9} and ids[:, 1].max() <= 15 and set(ids[:, 2]) == set(range(12))
    assert (ids[:, 0] == 8).sum() == 16 * 12 and (ids[:, 0] == 9).sum() == 14 * 12
    spacing = np.sort(np.linalg.norm(layout[:, None] - layout[None], axis=2), axis=1)[:, 1]
    assert spacing.min() > 0.002  # no two taxels on top of each other


def test_raw_is_uint8_near_noload_at_rest_and_lower_under_pressure() -> None:
    clock = SimClock()
    skin = _open(clock)
    clock.advance_s(0.1)
    rest = skin.read()
    assert rest.raw.dtype == np.uint8 and rest.raw.shape == (360,)
    live = skin.valid
    assert abs(np.median(rest.raw[live]) - 240) <= 3
    assert np.all(rest.pressure == 0.0)
    i = _good_taxel(skin)
    skin.press(skin.layout[i], 3.0, 0.008, 1.0)
    clock.advance_s(0.1)
    touched = skin.read()
    assert int(touched.raw[i]) < int(rest.raw[i]) - 30  # lower = more pressure
    assert touched.pressure[i] > 30 and np.all(touched.pressure >= 0)
    far = np.linalg.norm(skin.layout - skin.layout[i], axis=1) > 0.03
    assert np.all(touched.pressure[far] == 0.0)


def test_response_is_monotone_in_force() -> None:
    clock = SimClock()
    skin = _open(clock, noise_counts=0.0)
    i = _good_taxel(skin)
    prev_resp = np.zeros(360)
    prev_p = -1.0
    for force in (0.2, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0):
        skin.release_all()
        skin.press(skin.layout[i], force, 0.01, 0.2)
        clock.advance_s(0.1)
        resp = skin.response(clock.now_ns())
        p = skin.read().pressure[i]
        assert np.all(resp >= prev_resp) and resp[i] > prev_resp[i]
        assert p > prev_p
        prev_resp, prev_p = resp, p
    assert prev_p < 255


def test_sliding_contact_moves_the_pressure_centre() -> None:
    clock = SimClock()
    skin = _open(clock)
    start = skin.layout[_good_taxel(skin)].copy()
    skin.press(start, 3.0, 0.008, 0.5, velocity_m_s=(-0.06, 0.0, 0.0))  # towards the wrist

    def centre_x() -> float:
        f = skin.read()
        return float(np.sum(f.pressure * skin.layout[:, 0]) / np.sum(f.pressure))

    clock.advance_s(0.05)
    x0 = centre_x()
    clock.advance_s(0.3)
    assert centre_x() < x0 - 0.012


def test_dead_taxels_are_flagged_invalid_and_read_zero_pressure() -> None:
    clock = SimClock()
    skin = _open(clock, n_dead_taxels=6)
    assert skin.dead.sum() == 6
    f = skin.read()
    assert not f.valid[skin.dead].any()
    assert set(f.raw[skin.dead].tolist()) <= {0, 255}
    for i in np.flatnonzero(skin.dead):
        skin.press(skin.layout[i], 5.0, 0.01, 1.0)
    clock.advance_s(0.2)
    f2 = skin.read()
    np.testing.assert_array_equal(f2.raw[skin.dead], f.raw[skin.dead])  # stuck
    assert np.all(f2.pressure[skin.dead] == 0.0)
    assert f2.pressure[f2.valid].max() > 30  # their live neighbours do feel it


def test_thermal_pads_are_not_pressure_channels() -> None:
    skin = _open(SimClock())
    thermal = np.isin(skin.taxel_ids[:, 2], (6, 10))
    assert not skin.read().valid[thermal].any()
    skin2 = _open(SimClock(), thermal_pads_valid=True, n_dead_taxels=0)
    assert skin2.read().valid[thermal].all()


def test_drift_is_compensated_like_skinmanager() -> None:
    """Untouched skin drifting by several counts: no false touches with compensation, false
    touches with a frozen baseline (compensation gain 0)."""
    outcomes = {}
    for gain in (0.2, 0.0):
        clock = SimClock()
        skin = _open(clock, drift_rate_counts_s=0.03, compensation_gain=gain, n_dead_taxels=0)
        start = skin.read().raw.astype(float)
        for _ in range(200):
            clock.advance_s(1.0)
            f = skin.read()
        moved = np.abs(f.raw.astype(float) - start)
        outcomes[gain] = (np.max(moved), np.count_nonzero(f.pressure))
    assert outcomes[0.2][0] > 8  # the raw values did drift
    assert outcomes[0.2][1] == 0
    assert outcomes[0.0][1] > 5


def test_baseline_freezes_during_a_long_contact() -> None:
    clock = SimClock()
    skin = _open(clock)
    i = _good_taxel(skin)
    skin.press(skin.layout[i], 3.0, 0.008, 30.0)
    clock.advance_s(0.5)
    p0 = skin.read().pressure[i]
    clock.advance_s(25.0)
    assert skin.read().pressure[i] == pytest.approx(p0, abs=5.0)


def test_calibrate_baseline_takes_clock_time_and_resets_compensation() -> None:
    clock = SimClock()
    skin = _open(clock, drift_rate_counts_s=0.05, n_dead_taxels=0)
    clock.advance_s(100.0)
    skin.read()
    assert np.max(np.abs(skin.compensation)) > 1.0
    t0 = clock.now_ns()
    skin.calibrate_baseline(1.0)
    assert clock.now_ns() - t0 == pytest.approx(1e9, abs=1e6)
    assert np.all(skin.compensation == 0.0)
    assert np.all(skin.threshold >= 1.0)
    skin.set_faults(skin.faults.__class__(freeze_after_s=1e-3))
    before = skin.baseline.copy()
    with pytest.raises(DeviceTimeoutError):
        skin.calibrate_baseline(0.5)  # a hung device: the old calibration is kept
    np.testing.assert_array_equal(skin.threshold >= 1.0, True)
    assert np.abs(skin.baseline - before).max() < 1.0
    skin.close()
    with pytest.raises(NotConnectedError):
        skin.calibrate_baseline()


def test_reproducible_from_the_seed() -> None:
    frames = []
    for _ in range(2):
        clock = SimClock()
        skin = _open(clock, seed=9)
        skin.press((-0.04, 0.0, 0.04), 2.0, 0.01, 1.0)
        clock.advance_s(0.5)
        frames.append(skin.read())
    np.testing.assert_array_equal(frames[0].raw, frames[1].raw)
    np.testing.assert_array_equal(frames[0].pressure, frames[1].pressure)


def test_rig_config_errors_name_the_key() -> None:
    rig = parse_rig({"devices": {"skin": {"backend": "sim.skin", "faults": {"drop_prob": 0.1}}}})
    assert rig.devices["skin"].config.faults.drop_prob == 0.1
    with pytest.raises(ConfigError, match="devices.skin.rate_hz"):
        parse_rig({"devices": {"skin": {"backend": "sim.skin", "rate_hz": 0}}})
    with pytest.raises(ConfigError, match="devices.skin.boards"):
        parse_rig({"devices": {"skin": {"backend": "sim.skin", "boards": [8, 20]}}})
