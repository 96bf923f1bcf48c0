"""``sim.ft``: gravity of the arm below the sensor, contacts, offset, drift, faults.

Physics checks are made against facts independent of the implementation: the weight of the
arm below the sensor points straight down in the world; a force through the sensor origin has
no moment; a force's moment grows with its lever arm; a sphere pushes the palm out along its
normal with stiffness times depth.
"""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.config import build_device, parse_rig
from tpc_hw.errors import ConfigError, DeviceIOError, StaleDataError
from tpc_hw.kinds.force_torque import ForceTorque
from tpc_hw.robot.ft_load import FtLoadModel
from tpc_hw.samples import Status
from tpc_hw.sim_backends.arm import DEFAULT_Q0, SimArm, SimArmConfig
from tpc_hw.sim_backends.base import FaultConfig
from tpc_hw.sim_backends.ft import SimForceTorque, SimForceTorqueConfig
from tpc_hw.sim_backends.skin import SimSkin, SimSkinConfig

QUIET = dict(noise_force_n=0.0, noise_torque_nm=0.0, offset_std_force_n=0.0,
             offset_std_torque_nm=0.0, drift_force_n_sqrt_s=0.0, drift_torque_nm_sqrt_s=0.0)


def _ft(clock: SimClock, seed: int = 0, skin: object = None, **kw: object) -> SimForceTorque:
    cfg = SimForceTorqueConfig(**kw)  # type: ignore[arg-type]
    return SimForceTorque(cfg, clock=clock, seed=seed, skin=skin)


def _step(clock: SimClock, s: float) -> None:
    clock.sleep_until(clock.now_ns() + round(s * 1e9))


def _world(ft: SimForceTorque, q: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    _, R = ft.model.frame_placement(q, ft.frame)
    return R @ w[:3], R @ w[3:]


def test_rig_builds_it_and_it_implements_the_protocol() -> None:
    rig = parse_rig({"devices": {"ft": {"backend": "sim.ft", "side": "left"}}})
    assert rig.devices["ft"].protocol == "ft"
    dev = build_device(rig.devices["ft"], SimClock())
    assert isinstance(dev, ForceTorque)
    with dev:
        s = dev.read()
    assert s.stamp.ok and s.frame == "l_arm_ft"
    assert s.force.shape == (3,) and s.torque.shape == (3,)


@pytest.mark.parametrize(("table", "key"), [({"rate_hz": 0.0}, "rate_hz"),
                                            ({"q": [0.0] * 6}, "devices.ft"),
                                            ({"faults": {"drop_prob": 3.0}}, "faults.drop_prob")])
def test_rig_errors_name_the_key(table: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        parse_rig({"devices": {"ft": {"backend": "sim.ft", **table}}})


@pytest.mark.parametrize("side", ["right", "left"])
def test_a_still_arm_reads_the_weight_below_the_sensor_straight_down(side: str) -> None:
    clock = SimClock()
    ft = _ft(clock, side=side, **QUIET)
    q = np.asarray(DEFAULT_Q0)
    with ft:
        s = ft.read()
    f_world, _ = _world(ft, q, s.wrench)
    m = FtLoadModel(side).mass_below_kg
    assert 1.0 < m < 4.0  # upper arm + forearm + hand of the iCub v2.5 model
    np.testing.assert_allclose(f_world, [0.0, 0.0, -9.81 * m], atol=1e-9)


def test_the_reading_follows_the_attached_arm_posture() -> None:
    clock = SimClock()
    arm = SimArm(SimArmConfig(noise_rad=0.0), clock=clock)
    ft = _ft(clock, **QUIET)
    ft.attach(arm=arm)
    with arm, ft:
        before = ft.read().wrench
        arm.activate()
        for _ in range(50):  # 0.5 s of elbow flexion at 0.3 rad/s
            arm.send_velocity(np.array([0, 0, 0, 0.3, 0, 0, 0]))
            _step(clock, 0.01)
        after = ft.read().wrench
        q = arm.true_q
    assert q[3] > np.radians(45) + 0.1
    np.testing.assert_allclose(after, FtLoadModel().gravity_wrench(q), atol=1e-9)
    assert np.linalg.norm(after[3:] - before[3:]) > 1e-3  # the moment of the weight changed


def test_a_push_through_the_sensor_origin_adds_its_force_and_no_moment() -> None:
    clock = SimClock()
    ft = _ft(clock, **QUIET)
    with ft:
        rest = ft.read().wrench
        ft.push([0.0, 0.0, 0.0], [3.0, -4.0, 12.0], 1.0, frame=ft.frame)
        _step(clock, 0.05)
        pushed = ft.read().wrench
    np.testing.assert_allclose(pushed[:3] - rest[:3], [3.0, -4.0, 12.0], atol=1e-9)
    np.testing.assert_allclose(pushed[3:] - rest[3:], 0.0, atol=1e-9)


def test_the_moment_of_a_push_grows_with_its_lever_arm_and_it_ends_on_time() -> None:
    clock = SimClock()
    ft = _ft(clock, **QUIET)
    with ft:
        rest = ft.read().wrench
        moments = []
        for x in (-0.05, -0.15):  # along the forearm, from the elbow toward the wrist
            ft.push([x, 0.0, 0.04], [0.0, 0.0, -5.0], 0.1)
            _step(clock, 0.05)
            moments.append(np.linalg.norm(ft.read().torque - rest[3:]))
            _step(clock, 0.1)
        np.testing.assert_allclose(ft.read().wrench, rest, atol=1e-9)
    assert moments[1] > moments[0] > 0.1


def test_the_teachers_touch_on_the_skin_pushes_into_the_forearm() -> None:
    clock = SimClock()
    skin = SimSkin(SimSkinConfig(), clock=clock)
    ft = _ft(clock, skin=skin, **QUIET)
    q = np.asarray(DEFAULT_Q0)
    with skin, ft:
        rest = ft.read().wrench
        skin.press([-0.05, 0.0, 0.04], 5.0, 0.01, 1.0)  # on top of the forearm (+z)
        _step(clock, 0.1)
        touched = ft.read().wrench
        skin.release_all()
        _step(clock, 0.1)
        released = ft.read().wrench
    f_world, _ = _world(ft, q, touched - rest)
    _, R_fa = ft.model.frame_placement(q, "r_forearm")
    np.testing.assert_allclose(np.linalg.norm(f_world), 5.0, rtol=1e-9)
    np.testing.assert_allclose(R_fa.T @ f_world, [0.0, 0.0, -5.0], atol=1e-9)  # inward
    np.testing.assert_allclose(released, rest, atol=1e-9)


def test_the_hand_meeting_an_object_is_pushed_out_by_stiffness_times_depth() -> None:
    clock = SimClock()
    ft = _ft(clock, object_stiffness_n_m=2000.0, **QUIET)
    q = np.asarray(DEFAULT_Q0)
    palm, _ = ft.model.frame_placement(q, "r_hand_dh_frame")
    with ft:
        rest = ft.read().wrench
        ft.set_object(palm + np.array([0.0, 0.0, 0.04]), 0.05)  # 1 cm deep, sphere above
        _step(clock, 0.05)
        f_world, _ = _world(ft, q, ft.read().wrench - rest)
        ft.set_object(palm + np.array([0.0, 0.0, 0.06]), 0.05)  # 1 cm clear
        _step(clock, 0.05)
        clear = ft.read().wrench
    np.testing.assert_allclose(f_world, [0.0, 0.0, -20.0], atol=1e-6)
    np.testing.assert_allclose(clear, rest, atol=1e-9)


def test_offset_calibration_removes_gravity_and_mounting_offset() -> None:
    clock = SimClock()
    ft = _ft(clock, seed=3, drift_force_n_sqrt_s=0.0, drift_torque_nm_sqrt_s=0.0)
    with ft:
        raw = np.mean([(_step(clock, 0.01), ft.read().wrench)[1] for _ in range(200)], axis=0)
        offset = ft.calibrate_offset(2.0)
        after = np.array([(_step(clock, 0.01), ft.read().wrench)[1] for _ in range(200)])
    truth = FtLoadModel().gravity_wrench(np.asarray(DEFAULT_Q0)) + ft.mount_offset
    assert np.linalg.norm(ft.mount_offset[:3]) > 0.5  # the seed drew a real offset
    np.testing.assert_allclose(offset, truth, atol=0.02)  # noise 0.05 N / sqrt(200 samples)
    np.testing.assert_allclose(raw, truth, atol=0.02)
    assert np.abs(after.mean(axis=0)[:3]).max() < 0.02
    np.testing.assert_allclose(ft.offset, offset)


def test_the_offset_drifts_after_calibration() -> None:
    clock = SimClock()
    ft = _ft(clock, seed=1, noise_force_n=0.0, noise_torque_nm=0.0, drift_force_n_sqrt_s=0.05)
    with ft:
        ft.calibrate_offset(0.5)
        _step(clock, 600.0)
        drifted = ft.read().force
    # a random walk of 0.05 N/sqrt(s) over 600 s: std 1.2 N per axis; 1e-3 N is far below
    assert np.abs(drifted).max() > 1e-3


def test_reproducible_from_the_seed() -> None:
    runs = []
    for _ in range(2):
        clock = SimClock()
        with _ft(clock, seed=7) as ft:
            _step(clock, 0.5)
            runs.append(ft.read().wrench)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_fault_knobs_fail_a_read_and_freeze_the_stream() -> None:
    clock = SimClock()
    ft = _ft(clock)
    with ft:
        ft.read()
        ft.set_faults(FaultConfig(fail_on_read=1))
        with pytest.raises(DeviceIOError):
            ft.read()
        ft.recover()
        ft.set_faults(FaultConfig())
        assert ft.read().stamp.ok
        ft.freeze_now()
        _step(clock, 0.5)
        with pytest.raises(StaleDataError):
            ft.read_latest(0.1)


def test_the_empty_sample_is_nan_and_waiting() -> None:
    clock = SimClock()
    ft = _ft(clock, faults=FaultConfig(latency_s=0.5))
    with ft:
        s = ft.read()
    assert s.stamp.status is Status.WAITING_FOR_FIRST_READ
    assert np.all(np.isnan(s.wrench))


def test_bad_scripting_input_is_refused() -> None:
    clock = SimClock()
    ft = _ft(clock)
    with pytest.raises(ValueError):
        ft.push([0, 0, np.nan], [0, 0, 1], 1.0)
    with pytest.raises(ValueError):
        ft.push([0, 0, 0], [0, 0, 1], 1.0, frame="no_such_frame")
    with pytest.raises(ValueError):
        ft.set_object([0, 0, 0], -1.0)
    with ft, pytest.raises(ValueError):
        ft.calibrate_offset(0.0)
