"""SimImu: the teleoperation chain angles -> sim IMUs -> N-pose calibration -> angles."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.clock import SimClock
from tpc_hw.errors import DeviceFaultError
from tpc_hw.interfaces import State
from tpc_hw.sim_backends.imu import GRAVITY_M_S2, SimImu, SimImuConfig
from tpc_hw.teleop.human_arm import NPoseCalibration

TARGET = np.deg2rad([60, 25, 20, 80, 40, 25, 10])


def _open(clock: SimClock, **cfg: object) -> SimImu:
    imu = SimImu(SimImuConfig(**cfg), clock=clock, seed=11)  # type: ignore[arg-type]
    imu.open()
    return imu


def _reach(t: float) -> np.ndarray:
    return TARGET * min(1.0, t / 2.0)


@pytest.mark.parametrize("side", ["right", "left"])
def test_round_trip_angles_within_noise(side: str) -> None:
    clock = SimClock()
    imu = _open(clock, side=side, heading_rad=0.8)
    cal = NPoseCalibration.from_npose(imu.read().quat, side=side)  # heading from the UA sensor
    imu.set_trajectory(_reach)
    errs = []
    for _ in range(300):
        clock.advance_s(0.01)
        frame = imu.read()
        errs.append(cal.angles(frame.quat) - imu.true_angles)
    errs = np.abs(np.array(errs))
    assert np.max(errs) < np.deg2rad(3.0)  # mounting tilt (0.02 rad) + noise + 3 s of drift
    assert np.median(errs) < np.deg2rad(1.0)


def test_with_latency_the_frames_show_the_arm_as_it_was() -> None:
    clock = SimClock()
    imu = _open(clock, orientation_noise_rad=0.0, heading_drift_rad_s=0.0,
                heading_walk_rad_sqrt_s=0.0)
    cal = NPoseCalibration.from_npose(imu.read().quat, heading_rad=0.0)
    imu.set_faults(imu.faults.__class__(latency_s=0.2))
    imu.set_trajectory(_reach)
    clock.advance_s(1.0)
    f = imu.read()
    np.testing.assert_allclose(cal.angles(f.quat), imu.true_angles, atol=1e-6)
    assert f.stamp.t_device_s == pytest.approx(0.8, abs=0.011)
    np.testing.assert_allclose(imu.true_angles, _reach(0.8), atol=0.01)


def test_noise_free_sim_is_exact_with_a_known_heading() -> None:
    clock = SimClock()
    imu = _open(clock, heading_rad=-2.0, orientation_noise_rad=0.0, heading_drift_rad_s=0.0,
                heading_walk_rad_sqrt_s=0.0, mount_tilt_rad=0.3,
                mount_about_long_axis_rad=(1.0, -2.0, 0.5))
    cal = NPoseCalibration.from_npose(imu.read().quat, heading_rad=-2.0)
    imu.set_angles(TARGET)
    clock.advance_s(0.05)
    np.testing.assert_allclose(cal.angles(imu.read().quat), TARGET, atol=1e-9)


def test_heading_drift_grows_and_realigning_in_npose_removes_it() -> None:
    clock = SimClock()
    imu = _open(clock, rate_hz=10.0, heading_drift_rad_s=0.005, heading_walk_rad_sqrt_s=0.0,
                orientation_noise_rad=0.0, mount_tilt_rad=0.0)
    cal = NPoseCalibration.from_npose(imu.read().quat, heading_rad=0.0)
    imu.set_angles(TARGET)
    clock.advance_s(0.1)
    early = np.max(np.abs(cal.angles(imu.read().quat) - TARGET))
    clock.advance_s(120.0)
    late = np.max(np.abs(cal.angles(imu.read().quat) - TARGET))
    assert np.max(np.abs(imu.heading_drift())) > 0.1
    assert late > early + np.deg2rad(2)
    imu.set_angles(np.zeros(7))  # the teacher goes back to the N-pose ...
    clock.advance_s(0.1)
    cal2 = cal.realign_heading(imu.read().quat)  # ... and the world yaws are re-estimated
    imu.set_angles(TARGET)
    clock.advance_s(0.1)
    assert np.max(np.abs(cal2.angles(imu.read().quat) - TARGET)) < np.deg2rad(0.1)


def test_acc_is_gravity_at_rest_and_gyro_is_bias() -> None:
    clock = SimClock()
    imu = _open(clock, acc_noise_m_s2=0.0, gyro_noise_rad_s=0.0, orientation_noise_rad=0.0,
                heading_drift_rad_s=0.0, heading_walk_rad_sqrt_s=0.0)
    imu.set_angles(TARGET)
    clock.advance_s(0.1)
    f = imu.read()
    np.testing.assert_allclose(np.linalg.norm(f.acc, axis=1), GRAVITY_M_S2, rtol=1e-6)
    for i in range(3):  # the accelerometer points up in the world
        up = Rotation.from_quat(f.quat[i], scalar_first=True).apply(f.acc[i])
        np.testing.assert_allclose(up / GRAVITY_M_S2, [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(f.gyro, imu.gyro_bias_rad_s, atol=1e-12)


def test_gyro_matches_the_trajectory_rate() -> None:
    clock = SimClock()
    imu = _open(clock, gyro_noise_rad_s=0.0, gyro_bias_rad_s=0.0, mount_tilt_rad=0.0,
                acc_noise_m_s2=0.0, orientation_noise_rad=0.0)
    rate = 0.8  # rad/s of shoulder flexion
    imu.set_trajectory(lambda t: np.array([rate * t, 0, 0, 0, 0, 0, 0]))
    clock.advance_s(0.5)
    f = imu.read()
    # all three segments turn with the upper arm about its lateral (z) axis
    np.testing.assert_allclose(f.gyro, np.tile([0.0, 0.0, rate], (3, 1)), atol=1e-6)
    # centripetal acceleration of the forearm sensor (0.3 + 0.8 * 0.27 m from the shoulder)
    r = 0.30 + 0.8 * 0.27
    specific = Rotation.from_quat(f.quat[1], scalar_first=True).apply(f.acc[1])
    radial = specific - np.array([0, 0, GRAVITY_M_S2])
    assert np.linalg.norm(radial) == pytest.approx(rate**2 * r, rel=0.05)


def test_reproducible_whatever_the_read_pattern() -> None:
    frames = []
    for step in (0.01, 0.37):
        clock = SimClock()
        imu = _open(clock)
        imu.set_trajectory(_reach)
        t = 0.0
        while t < 3.0:
            clock.advance_s(step)
            t += step
            imu.read()
        clock.sleep_until(SimClock().now_ns() + 4_000_000_000)
        frames.append(imu.read())
    assert frames[0].stamp.seq == frames[1].stamp.seq
    np.testing.assert_array_equal(frames[0].quat, frames[1].quat)
    np.testing.assert_array_equal(frames[0].gyro, frames[1].gyro)


def test_counter_is_a_wrapping_uint16_packet_counter() -> None:
    clock = SimClock()
    imu = _open(clock, rate_hz=2000.0)
    clock.advance_s(33.0)  # 66000 samples
    f = imu.read()
    assert f.counter[0] == f.stamp.seq % 65536 and np.all(f.counter == f.counter[0])


def test_a_trajectory_failing_later_faults_the_device() -> None:
    clock = SimClock()
    imu = _open(clock)
    imu.set_trajectory(lambda t: np.zeros(7) if t < 0.5 else np.full(7, np.nan))
    clock.advance_s(0.3)
    assert imu.read().stamp.ok
    clock.advance_s(0.5)
    with pytest.raises(DeviceFaultError, match="trajectory"):
        imu.read()
    assert imu.state is State.ERROR


def test_bad_trajectory_is_refused() -> None:
    clock = SimClock()
    imu = _open(clock)
    with pytest.raises(ValueError):
        imu.set_angles(np.zeros(3))
    with pytest.raises(ValueError):
        imu.set_trajectory(lambda t: np.full(7, np.nan))
    with pytest.raises(TypeError):
        imu.set_trajectory(42)  # type: ignore[arg-type]


@pytest.mark.parametrize("side", ["right", "left"])
def test_stacked_segment_orientations_equal_the_single_evaluation(side: str) -> None:
    from tpc_hw.sim_backends.imu import _world_matrices_2
    from tpc_hw.teleop.human_arm import HumanArm

    arm = HumanArm(side)
    angles = np.random.default_rng(5).uniform(-1.5, 1.5, (2, 7))
    stacked = _world_matrices_2(arm.s, angles, 0.7)
    for a, m in zip(angles, stacked, strict=True):
        np.testing.assert_allclose(m, arm.world_matrices(a, 0.7), atol=1e-12)
