"""``icub.yarp`` end to end against the Python YARP emulator (name server + 16-joint board on
127.0.0.1). Waits are bounded polls for a condition, never timed asserts."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from tests.contract.harnesses.yarp import PREFIX, Q0_DEG, make_yarp
from tpc_hw.clock import MonotonicClock
from tpc_hw.config import parse_rig
from tpc_hw.drivers.yarp.controlboard import IcubYarpArm, IcubYarpArmConfig
from tpc_hw.errors import (
    ConfigError,
    DeviceError,
    DeviceFaultError,
    DeviceIOError,
    DeviceTimeoutError,
    LifecycleError,
    LimitViolationError,
    ProtocolError,
)
from tpc_hw.interfaces import State
from tpc_hw.sim_backends.emulators.yarp_controlboard import V, YarpEmulator, _v


def wait_for(cond: Callable[[], bool], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached within the bound")
        time.sleep(0.005)


@contextlib.contextmanager
def arm(**board_kw: object) -> Iterator[tuple[IcubYarpArm, YarpEmulator]]:
    from tests.contract.harnesses.yarp import emulator_of

    with make_yarp(MonotonicClock(), **board_kw) as dev:
        dev.open()
        wait_for(lambda: dev.read().stamp.ok)
        yield dev, emulator_of(dev)


def test_reads_the_seven_arm_joints_in_rad() -> None:
    with arm() as (dev, _):
        s = dev.read()
        assert s.q.shape == (7,) and s.names == dev.joint_names
        np.testing.assert_allclose(s.q, np.radians(Q0_DEG[:7]), atol=1e-9)
        np.testing.assert_allclose(s.dq, 0.0, atol=1e-9)


def test_limits_come_from_the_peer_when_it_answers() -> None:
    with arm() as (dev, emu):
        lim = dev.limits
        np.testing.assert_allclose(np.degrees(lim.q_min), emu.board.qmin[:7])
        np.testing.assert_allclose(np.degrees(lim.q_max), emu.board.qmax[:7])
        # vlim of the board is 50 deg/s, tighter than the model and the 1 rad/s cap
        np.testing.assert_allclose(lim.dq_max, math.radians(50.0))
        assert all(s == "q:peer dq:peer" for s in dev.peer_limit_sources)


def test_limits_fall_back_to_the_model_when_llim_fails_like_the_350_fake() -> None:
    from tpc_hw.robot.limits import icub_arm_limits

    with arm(limits_fail=True) as (dev, _):
        model = icub_arm_limits("right")
        np.testing.assert_allclose(dev.limits.q_min, model.q_min)
        np.testing.assert_allclose(dev.limits.q_max, model.q_max)
        assert all(s.startswith("q:config") for s in dev.peer_limit_sources)
        assert "llim" in dev.limits.sources[0]


def test_velocity_stream_moves_only_the_commanded_joint_and_the_hand_never() -> None:
    with arm() as (dev, emu):
        dev.activate()
        modes = emu.board.modes
        assert modes[:7] == [V["vel"]] * 7 and modes[7:] == [V["pos"]] * 9
        hand_before = list(emu.board.q[7:])
        v = np.zeros(7)
        v[1] = 0.2  # shoulder roll, rad/s
        q0 = dev.read().q.copy()
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            dev.send_velocity(v)
            time.sleep(0.02)
        wait_for(lambda: dev.read().q[1] - q0[1] > 0.03)
        s = dev.read()
        assert abs(s.dq[1] - 0.2) < 0.1
        moved = np.abs(s.q - q0) > 1e-6
        assert moved.tolist() == [False, True, False, False, False, False, False]
        assert emu.board.q[7:] == hand_before


def test_driver_watchdog_keeps_the_stream_alive_then_zeroes_it() -> None:
    with arm() as (dev, emu):
        dev.activate()
        v = np.zeros(7)
        v[3] = 0.1
        dev.send_velocity(v)  # once: the driver must refresh it (the board forgets in 0.1 s)
        wait_for(lambda: dev.watchdog_trips == 1, timeout_s=2.0)
        wait_for(lambda: emu.board.vref[3] == 0.0)  # the zero is on its way
        wait_for(lambda: abs(dev.read().dq[3]) < 1e-9)
        q_stopped = dev.read().q[3]
        # it moved for ~watchdog_s, far longer than the board's own 0.1 s velocity timeout
        assert q_stopped - math.radians(Q0_DEG[3]) > 0.5 * 0.1 * dev.watchdog_s
        n = emu.board.stream_commands
        wait_for(lambda: emu.board.stream_commands > n + 3)  # zeros keep flowing
        assert emu.board.vref[3] == 0.0


def test_limit_violations_stop_the_arm_and_name_the_joint() -> None:
    with arm() as (dev, emu):
        dev.activate()
        v = np.zeros(7)
        v[0] = -0.1
        dev.send_velocity(v)
        wait_for(lambda: emu.board.vref[0] != 0.0)
        too_fast = np.zeros(7)
        too_fast[2] = 2 * dev.limits.dq_max[2]
        with pytest.raises(LimitViolationError, match=dev.joint_names[2]):
            dev.send_velocity(too_fast)
        wait_for(lambda: emu.board.vref[0] == 0.0)
        with pytest.raises(LimitViolationError, match="not finite"):
            dev.send_velocity(np.full(7, np.nan))
        with pytest.raises(ValueError):
            dev.send_velocity(np.zeros(16))


def test_joint_at_its_limit_is_not_driven_further() -> None:
    q0 = list(Q0_DEG)
    q0[3] = 106.0  # elbow at q_max
    with YarpEmulator(PREFIX, 16, q0_deg=q0) as emu:
        cfg = IcubYarpArmConfig(name_server=f"{emu.host}:{emu.port}", prefix=PREFIX)
        with IcubYarpArm(cfg) as dev:
            wait_for(lambda: dev.read().stamp.ok)
            dev.activate()
            v = np.zeros(7)
            v[3] = 0.3
            dev.send_velocity(v)  # the first write is the caller's own; refreshes are guarded
            wait_for(lambda: emu.board.stream_commands > 5)
            assert emu.board.vref[3] == 0.0


def test_position_direct_stream() -> None:
    with arm() as (dev, emu):
        dev.activate()
        target = dev.read().q.copy()
        target[4] += 0.1
        dev.send_position(target)
        assert emu.board.modes[:7] == [V["posd"]] * 7
        wait_for(lambda: abs(dev.read().q[4] - target[4]) < 1e-6)
        far = target.copy()
        far[4] += 0.5
        with pytest.raises(LimitViolationError, match="step"):
            dev.send_position(far)
        dev.send_velocity(np.zeros(7))  # back to velocity mode
        assert emu.board.modes[:7] == [V["vel"]] * 7


def test_a_joint_in_hardware_fault_refuses_activation_by_name() -> None:
    with arm() as (dev, emu):
        emu.board.hw_fault(5)
        with pytest.raises(DeviceFaultError, match=r"r_wrist_pitch=\[hwfa\]"):
            dev.activate()
        assert dev.state is State.INACTIVE
        with pytest.raises(LifecycleError):
            dev.send_velocity(np.zeros(7))


def test_commands_need_active_and_stop_is_always_allowed() -> None:
    with arm() as (dev, emu):
        with pytest.raises(LifecycleError):
            dev.send_velocity(np.zeros(7))
        n = emu.board.stream_commands
        dev.stop()  # an inactive arm may still be told to hold still
        wait_for(lambda: emu.board.stream_commands > n)


def test_peer_crash_is_an_error_and_recover_reconnects() -> None:
    with arm() as (dev, emu):
        dev.activate()
        emu.board.drop_clients()
        with pytest.raises(DeviceIOError):
            wait_for(lambda: dev.read() is None)
        assert dev.state is State.ERROR
        with pytest.raises(LifecycleError):
            dev.send_velocity(np.zeros(7))
        dev.recover()
        wait_for(lambda: dev.read().stamp.ok)
        dev.activate()
        dev.send_velocity(np.zeros(7))


def test_name_server_unreachable_or_port_unknown() -> None:
    with YarpEmulator(PREFIX, 16) as emu:
        cfg = IcubYarpArmConfig(name_server=f"{emu.host}:{emu.port}", prefix="/icub/left_arm")
        with pytest.raises(DeviceIOError, match="not registered"):
            IcubYarpArm(cfg).open()
        port = emu.port
    cfg = IcubYarpArmConfig(name_server=f"127.0.0.1:{port}", prefix=PREFIX, timeout_s=0.2)
    dev = IcubYarpArm(cfg)
    with pytest.raises(DeviceError):
        dev.open()
    assert dev.state is State.CLOSED


def test_wrong_protocol_or_axes_is_refused_at_open() -> None:
    with YarpEmulator(PREFIX, 12) as emu:
        cfg = IcubYarpArmConfig(name_server=f"{emu.host}:{emu.port}", prefix=PREFIX)
        with pytest.raises(ProtocolError, match="12"):
            IcubYarpArm(cfg).open()
    with YarpEmulator(PREFIX, 16) as emu:
        original = emu.board._rpc_locked

        def yarp4(cmd: list) -> list | None:
            if cmd[1] == _v("prot"):
                return None  # a YARP 4 board has no vocab RPC: [fail]
            return original(cmd)

        emu.board._rpc_locked = yarp4  # type: ignore[method-assign]
        cfg = IcubYarpArmConfig(name_server=f"{emu.host}:{emu.port}", prefix=PREFIX)
        with pytest.raises(ProtocolError, match="YARP 4"):
            IcubYarpArm(cfg).open()


def test_rpc_timeout_fails_open_and_a_late_reply_is_never_taken_for_another() -> None:
    from tpc_hw.drivers.yarp import nameserver
    from tpc_hw.drivers.yarp.bottle import vocab
    from tpc_hw.drivers.yarp.client import RpcClient

    with YarpEmulator(PREFIX, 16) as emu:
        emu.board.rpc_delay_s = 0.3
        cfg = IcubYarpArmConfig(name_server=f"{emu.host}:{emu.port}", prefix=PREFIX,
                                timeout_s=0.1)
        dev = IcubYarpArm(cfg)
        with pytest.raises(DeviceTimeoutError):
            dev.open()
        assert dev.state is State.CLOSED
        c = nameserver.query(emu.host, emu.port, f"{PREFIX}/rpc:i")
        rpc = RpcClient(c.host, c.port, timeout_s=0.1)
        with pytest.raises(DeviceTimeoutError):
            rpc.call([vocab("get"), vocab("axes")])
        emu.board.rpc_delay_s = 0.0
        with pytest.raises(DeviceIOError, match="earlier failure"):
            rpc.call([vocab("get"), vocab("prot")])


def test_config_from_a_rig_and_its_errors() -> None:
    rig = parse_rig({"devices": {"arm": {"backend": "icub.yarp", "name_server": "10.0.0.2:10000",
                                         "prefix": "/icub/left_arm", "side": "left"}}})
    spec = rig.devices["arm"]
    assert spec.protocol == "arm" and spec.config.side == "left"
    with pytest.raises(ConfigError, match="name_server"):
        IcubYarpArmConfig(name_server="no-port")
    with pytest.raises(ConfigError, match="stream_period_s"):
        IcubYarpArmConfig(watchdog_s=0.02, stream_period_s=0.02)
    with pytest.raises(ConfigError, match="prefix"):
        parse_rig({"devices": {"arm": {"backend": "icub.yarp", "prefix": "icub"}}})
