"""The simulated iCub arm: lifecycle, limits, tracking, watchdog, measurement, faults, config."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from tpc_hw.clock import MonotonicClock, SimClock
from tpc_hw.config import build_device, parse_dataclass, parse_rig
from tpc_hw.errors import (
    ConfigError,
    DeviceIOError,
    LifecycleError,
    LimitViolationError,
    NotConnectedError,
    StaleDataError,
)
from tpc_hw.interfaces import ArmJoints, State
from tpc_hw.robot.limits import icub_arm_limits
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig
from tpc_hw.sim_backends.base import FaultConfig

EXACT = {"noise_rad": 0.0, "noise_dq_rad_s": 0.0, "encoder_resolution_rad": 0.0}


def make(clock: SimClock, **cfg: object) -> SimArm:
    return SimArm(SimArmConfig(**cfg), clock=clock, name="arm", seed=3)  # type: ignore[arg-type]


@pytest.fixture
def clock() -> SimClock:
    return SimClock()


@pytest.fixture
def arm(clock: SimClock) -> Iterator[SimArm]:
    dev = make(clock, **EXACT)
    dev.open()
    dev.activate()
    yield dev
    dev.close()


def feed(
    arm: SimArm, clock: SimClock, dq: np.ndarray, seconds: float, period: float = 0.01
) -> None:
    """Stream the same velocity for ``seconds`` (keeps the watchdog fed)."""
    for _ in range(round(seconds / period)):
        arm.send_velocity(dq)
        clock.advance_s(period)


def test_implements_arm_joints_with_the_real_limits(clock: SimClock) -> None:
    dev = make(clock, side="left")
    assert isinstance(dev, ArmJoints)
    lim = icub_arm_limits("left")
    assert dev.joint_names == lim.names and dev.joint_names[0] == "l_shoulder_pitch"
    np.testing.assert_array_equal(dev.limits.dq_max, lim.dq_max)
    assert dev.watchdog_s == pytest.approx(0.1)


def test_first_read_is_the_start_posture(clock: SimClock) -> None:
    dev = make(clock)
    dev.open()
    s = dev.read()
    assert s.stamp.ok
    np.testing.assert_allclose(s.q, SimArmConfig().q0, atol=1e-3)
    assert np.all(np.abs(s.dq) < 0.01)
    dev.close()


def test_commands_are_refused_unless_active(clock: SimClock) -> None:
    dev = make(clock)
    with pytest.raises(NotConnectedError):
        dev.send_velocity(np.zeros(7))
    with pytest.raises(NotConnectedError):
        dev.stop()
    dev.open()
    with pytest.raises(LifecycleError):
        dev.send_velocity(np.zeros(7))
    with pytest.raises(LifecycleError):
        dev.send_position(np.asarray(SimArmConfig().q0))
    dev.stop()  # allowed in any open state
    dev.close()


def test_velocity_is_tracked_with_the_first_order_lag(arm: SimArm, clock: SimClock) -> None:
    q0 = arm.read().q.copy()
    v = np.zeros(7)
    v[3] = 0.5  # elbow, rad/s
    tau = arm.config.tau_s
    feed(arm, clock, v, 0.05, period=0.005)
    s = arm.read()
    t = 0.05
    assert s.dq[3] == pytest.approx(v[3] * (1 - math.exp(-t / tau)), rel=1e-6)
    expected = v[3] * (t - tau * (1 - math.exp(-t / tau)))
    assert s.q[3] - q0[3] == pytest.approx(expected, rel=1e-6)
    np.testing.assert_allclose(np.delete(s.q - q0, 3), 0.0, atol=1e-12)
    np.testing.assert_allclose(arm.commanded_velocity, v)


@pytest.mark.parametrize("bad", [2.0, np.nan, np.inf])
def test_velocity_beyond_the_limit_raises_and_stops(
    arm: SimArm, clock: SimClock, bad: float
) -> None:
    v = np.zeros(7)
    v[0] = -0.5
    feed(arm, clock, v, 0.1)
    cmd = v.copy()
    cmd[2] = bad * arm.limits.dq_max[2] if np.isfinite(bad) else bad
    with pytest.raises(LimitViolationError, match="shoulder_yaw"):
        arm.send_velocity(cmd)
    np.testing.assert_array_equal(arm.commanded_velocity, np.zeros(7))
    clock.advance_s(0.2)
    assert np.all(np.abs(arm.read().dq) < 1e-3)
    assert arm.state is State.ACTIVE  # a refused command is not a device fault


def test_wrong_shape_raises_value_error_and_stops(arm: SimArm, clock: SimClock) -> None:
    feed(arm, clock, np.full(7, 0.1), 0.05)
    with pytest.raises(ValueError, match="shape"):
        arm.send_velocity(np.zeros(6))
    np.testing.assert_array_equal(arm.commanded_velocity, np.zeros(7))


def test_joint_stops_at_its_position_limit(arm: SimArm, clock: SimClock) -> None:
    v = np.zeros(7)
    v[3] = arm.limits.dq_max[3]  # elbow towards flexion at full speed
    peak = -np.inf
    for _ in range(200):  # 2 s, much longer than needed to reach the limit
        arm.send_velocity(v)
        clock.advance_s(0.01)
        peak = max(peak, arm.true_q[3], arm.read().q[3])
    assert peak <= arm.limits.q_max[3]
    assert arm.true_q[3] == pytest.approx(arm.limits.q_max[3])
    assert abs(arm.read().dq[3]) < 1e-9


def test_position_stream_reaches_the_target_within_the_velocity_limit(
    arm: SimArm, clock: SimClock
) -> None:
    target = np.asarray(arm.config.q0) + np.deg2rad([-40, 20, 30, 40, 30, -30, 10])
    fastest = 0.0
    for _ in range(300):
        arm.send_position(target)
        clock.advance_s(0.01)
        fastest = max(fastest, float(np.max(np.abs(arm.read().dq) / arm.limits.dq_max)))
    np.testing.assert_allclose(arm.read().q, target, atol=1e-4)
    assert 0.5 < fastest <= 1.0 + 1e-9


def test_position_target_outside_the_limits_raises_and_stops(arm: SimArm, clock: SimClock) -> None:
    feed(arm, clock, np.full(7, 0.1), 0.05)
    target = np.asarray(arm.config.q0).copy()
    target[1] = arm.limits.q_min[1] - 0.01
    with pytest.raises(LimitViolationError, match="shoulder_roll"):
        arm.send_position(target)
    np.testing.assert_array_equal(arm.commanded_velocity, np.zeros(7))


def test_watchdog_zeroes_a_silent_stream_and_counts_the_trip(arm: SimArm, clock: SimClock) -> None:
    v = np.zeros(7)
    v[0] = -0.3
    feed(arm, clock, v, 1.0, period=0.05)  # commands every 50 ms < 100 ms: no trip
    assert arm.watchdog_trips == 0
    assert arm.read().dq[0] == pytest.approx(-0.3, rel=1e-3)
    arm.send_velocity(v)
    clock.advance_s(0.099)
    np.testing.assert_allclose(arm.commanded_velocity, v)
    clock.advance_s(0.002)
    arm.read()
    np.testing.assert_array_equal(arm.commanded_velocity, np.zeros(7))
    assert arm.watchdog_trips == 1
    clock.advance_s(0.3)
    q1 = arm.read().q.copy()
    clock.advance_s(0.5)
    np.testing.assert_allclose(arm.read().q, q1, atol=1e-9)  # stopped
    assert arm.watchdog_trips == 1  # one silent stream, one trip


def test_watchdog_also_ends_a_position_stream(arm: SimArm, clock: SimClock) -> None:
    target = np.asarray(arm.config.q0).copy()
    target[0] -= 1.0
    arm.send_position(target)
    clock.advance_s(0.4)  # watchdog at 0.1 s, then the velocity decays (tau 20 ms)
    q1 = arm.read().q.copy()
    clock.advance_s(0.5)
    np.testing.assert_allclose(arm.read().q, q1, atol=1e-6)
    assert q1[0] > target[0] + 0.5  # it stopped on the way, not at the target
    assert arm.watchdog_trips == 1


@pytest.mark.parametrize("how", ["deactivate", "stop", "fail"])
def test_deactivate_stop_and_fault_zero_the_velocity(
    arm: SimArm, clock: SimClock, how: str
) -> None:
    feed(arm, clock, np.full(7, 0.2) * np.array([-1, 1, 1, 1, 1, -1, 1]), 0.1)
    if how == "deactivate":
        arm.deactivate()
    elif how == "stop":
        arm.stop()
    else:
        arm.fail(DeviceIOError("cable pulled"))
    np.testing.assert_array_equal(arm.commanded_velocity, np.zeros(7))
    clock.advance_s(0.3)
    q1 = arm.true_q
    clock.advance_s(0.3)
    np.testing.assert_allclose(arm.true_q, q1, atol=1e-6)


def test_injected_read_failure_puts_the_arm_in_error_until_recover(clock: SimClock) -> None:
    dev = make(clock, faults=FaultConfig(fail_on_read=3))
    dev.open()
    dev.activate()
    dev.send_velocity(np.full(7, 0.1))
    dev.read()
    dev.read()
    with pytest.raises(DeviceIOError):
        dev.read()
    assert dev.state is State.ERROR
    np.testing.assert_array_equal(dev.commanded_velocity, np.zeros(7))
    with pytest.raises(LifecycleError):
        dev.send_velocity(np.zeros(7))
    dev.recover()
    assert dev.state is State.INACTIVE
    assert dev.read().stamp.ok
    dev.close()


def test_frozen_arm_goes_stale(clock: SimClock) -> None:
    dev = make(clock, faults=FaultConfig(freeze_after_s=0.2))
    dev.open()
    clock.advance_s(0.1)
    dev.read_latest(0.05)
    clock.advance_s(0.3)
    with pytest.raises(StaleDataError):
        dev.read_latest(0.05)
    dev.close()


def test_dropped_samples_leave_gaps_in_seq(clock: SimClock) -> None:
    dev = make(clock, faults=FaultConfig(drop_prob=0.5), rate_hz=100.0)
    dev.open()
    seqs = []
    for _ in range(100):
        clock.advance_s(0.01)
        seqs.append(dev.read().stamp.seq)
    assert dev.dropped > 10
    assert len(set(seqs)) < 90
    dev.close()


def test_encoder_quantisation_and_noise(clock: SimClock) -> None:
    res = 2 * math.pi / 4096
    dev = make(clock, encoder_resolution_rad=res, noise_rad=0.0, noise_dq_rad_s=0.0)
    dev.open()
    q = dev.read().q
    np.testing.assert_allclose(q / res, np.round(q / res), atol=1e-9)
    assert np.max(np.abs(q - dev.true_q)) <= res / 2 + 1e-12
    dev.close()
    noisy = make(clock, noise_rad=1e-3, encoder_resolution_rad=0.0)
    noisy.open()
    samples = []
    for _ in range(400):
        clock.advance_s(0.001)
        samples.append(noisy.read().q)
    std = np.std(np.array(samples), axis=0)
    assert np.all((std > 0.7e-3) & (std < 1.3e-3))
    noisy.close()


def test_same_seed_same_readings(clock: SimClock) -> None:
    def run() -> np.ndarray:
        c = SimClock()
        dev = SimArm(SimArmConfig(noise_rad=1e-3), clock=c, seed=42)
        dev.open()
        out = []
        for _ in range(20):
            c.advance_s(0.005)
            out.append(dev.read().q)
        return np.array(out)

    np.testing.assert_array_equal(run(), run())


def test_config_is_validated_and_builds_from_a_rig() -> None:
    with pytest.raises(ValueError, match="q0"):
        SimArmConfig(q0=(0.0,) * 7)  # elbow 0 is outside [15, 106] deg
    with pytest.raises(ConfigError, match="watchdog_s"):
        parse_dataclass(SimArmConfig, {"watchdog_s": 0.0}, source="rig.toml", prefix="devices.a")
    with pytest.raises(ConfigError, match="side"):
        parse_dataclass(SimArmConfig, {"side": "middle"}, source="rig.toml")
    rig = parse_rig(
        {"devices": {"left_arm": {"backend": "sim.arm", "side": "left", "watchdog_s": 0.2,
                                  "faults": {"drop_prob": 0.1}}}},
        source="test",
    )
    dev = build_device(rig.devices["left_arm"], SimClock())
    assert isinstance(dev, SimArm)
    assert dev.joint_names[0] == "l_shoulder_pitch" and dev.watchdog_s == 0.2
    assert dev.faults.drop_prob == 0.1



def test_physics_thread_keeps_the_arm_moving_without_reads_and_stops_on_close():
    import threading
    import time as _time

    arm = SimArm(SimArmConfig(physics_thread=True), clock=MonotonicClock(), name="threaded")
    arm.open()
    try:
        first = arm.read()  # a sample exists as soon as open() returns
        assert first.stamp.seq >= 0
        arm.activate()
        arm.send_velocity(np.full(7, 0.05))
        th = arm._physics
        assert th is not None and th.is_alive()
        deadline = _time.monotonic() + 10.0  # bounded wait for the thread's next samples
        while arm.physics_steps < 100 and _time.monotonic() < deadline:
            _time.sleep(0.01)
        later = arm.read()
        assert later.stamp.seq > first.stamp.seq  # sampled by the thread, not by read()
        assert np.all(later.q[:4] > first.q[:4])  # moving at 0.05 rad/s on every joint
        assert arm.physics_cpu_ns > 0
    finally:
        arm.close()
    assert arm._physics is None and not th.is_alive()
    assert not any(t.name == "threaded-physics" for t in threading.enumerate())
    # on a simulated clock the option is ignored: the physics stays lazy and deterministic
    sim = SimArm(SimArmConfig(physics_thread=True), clock=SimClock(), name="lazy")
    sim.open()
    assert sim._physics is None
    sim.close()
