"""Differential heading drift observed from the elbow and wrist constraints."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.sim_backends.imu import SimImu, SimImuConfig
from tpc_hw.teleop.drift import HeadingDriftObserver
from tpc_hw.teleop.human_arm import NPoseCalibration


def _reaching(t: float) -> np.ndarray:
    """A teacher moving about a reaching pose (forearm roughly horizontal), rad."""
    return np.array([0.6 + 0.3 * np.sin(0.5 * t), 0.3 + 0.1 * np.sin(0.3 * t),
                     0.2 * np.sin(0.4 * t), 1.2 + 0.3 * np.sin(0.7 * t), 0.5 * np.sin(0.6 * t),
                     0.3 * np.sin(0.9 * t), 0.15 * np.sin(1.1 * t)])


def _run(drift_rates: tuple[float, float, float], traj, seconds: float = 40.0,
         offsets: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    clock = SimClock()
    imu = SimImu(SimImuConfig(rate_hz=25.0, heading_drift_rad_s=0.0, heading_walk_rad_sqrt_s=0.0,
                              world_yaw_offset_rad=offsets), clock=clock, seed=2)
    imu.drift_rate_rad_s = np.asarray(drift_rates, dtype=float)
    imu.open()
    cal = NPoseCalibration.from_npose(imu.read().quat)
    obs = HeadingDriftObserver(cal, gain=0.05)
    imu.set_trajectory(traj)
    plain, observed = [], []
    for _ in range(round(seconds * 25)):
        clock.advance_s(0.04)
        f = imu.read()
        plain.append(np.abs(cal.angles(f.quat) - imu.true_angles))
        observed.append(np.abs(obs.angles(f.quat) - imu.true_angles))
    return imu, obs, np.array(plain), np.array(observed)


def test_observer_follows_differential_drift_of_forearm_and_hand() -> None:
    imu, obs, plain, observed = _run((0.0, 0.01, -0.01), _reaching)
    last = slice(-250, None)  # the last 10 s
    assert np.max(plain[last, 3:]) > np.deg2rad(15)  # uncorrected, the wrist is far off
    assert np.max(observed[last, 3:]) < np.deg2rad(6)
    assert np.median(observed[last, 3:]) < np.deg2rad(1.5)
    # the estimated yaw corrections undo the (relative) drift of the forearm and the hand
    drift = imu.heading_drift()
    np.testing.assert_allclose(obs.world_yaw[1:], -(drift[1:] - drift[0]), atol=0.05)


def test_unaligned_imu_worlds_break_the_npose_calibration() -> None:
    # xsens_xbus.md §7.2 step 1: the sensors must share one world (heading reset) before the
    # N-pose; a one-pose calibration absorbs the offsets at the calibration pose only
    _, _, plain, _ = _run((0.0, 0.0, 0.0), _reaching, seconds=10.0, offsets=(0.0, 0.4, -0.3))
    assert np.max(plain[:, 3:]) > np.deg2rad(15)
    _, _, aligned, _ = _run((0.0, 0.0, 0.0), _reaching, seconds=10.0)
    assert np.max(aligned[:, 3:]) < np.deg2rad(2)


def test_common_drift_is_invisible_and_left_alone() -> None:
    imu, obs, plain, observed = _run((0.01, 0.01, 0.01), _reaching, seconds=20.0)
    assert np.max(np.abs(obs.world_yaw)) < 0.02
    np.testing.assert_allclose(observed[:, 3:], plain[:, 3:], atol=np.deg2rad(1.0))


def test_hanging_forearm_hides_the_elbow_drift_and_its_estimate_holds() -> None:
    # forearm vertical: its yaw relative to the upper arm is unobservable; the wrist's is not
    imu, obs, _, _ = _run((0.0, 0.01, 0.0), lambda t: np.zeros(7), seconds=10.0)
    drift = imu.heading_drift()
    assert drift[1] > 0.09
    assert abs(obs.world_yaw[1]) < 0.02
    assert obs.world_yaw[2] - obs.world_yaw[1] == pytest.approx(-(drift[2] - drift[1]), abs=0.03)


def test_update_and_angles_agree() -> None:
    clock = SimClock()
    imu = SimImu(clock=clock, seed=1)
    imu.open()
    cal = NPoseCalibration.from_npose(imu.read().quat)
    a, b = HeadingDriftObserver(cal), HeadingDriftObserver(cal)
    imu.set_trajectory(_reaching)
    for _ in range(20):
        clock.advance_s(0.05)
        q = imu.read().quat
        np.testing.assert_allclose(a.angles(q), b.update(q).angles(q), atol=1e-12)
    np.testing.assert_allclose(a.world_yaw, b.calibration.world_yaw, atol=1e-15)


def test_bad_gain_is_refused() -> None:
    clock = SimClock()
    imu = SimImu(clock=clock)
    imu.open()
    with pytest.raises(ValueError):
        HeadingDriftObserver(NPoseCalibration.from_npose(imu.read().quat), gain=0.0)
