"""``xsens.xbus`` end to end: the real driver (pyserial) on three ptys against emulated MTi
devices (written from the protocol reference, not from the driver's codec)."""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from tpc_hw.clock import MonotonicClock, SimClock
from tpc_hw.config import parse_dataclass
from tpc_hw.drivers.xsens import XsensXbus, XsensXbusConfig
from tpc_hw.drivers.xsens.messages import MID
from tpc_hw.errors import ConfigError, DeviceFaultError, DeviceIOError, StaleDataError
from tpc_hw.interfaces import State
from tpc_hw.registry import get_backend
from tpc_hw.samples import Status
from tpc_hw.sim_backends.emulators.xsens_mti import DeviceSource, MtiEmulator, spin_source


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.005)


@contextlib.contextmanager
def imus(n: int = 3, *, kw: list[dict[str, Any]] | None = None) -> Iterator[list[MtiEmulator]]:
    with tempfile.TemporaryDirectory(prefix="tpc-xsens-test-") as tmp:
        emus = [MtiEmulator(os.path.join(tmp, f"mti{i}"), device_id=0x03880200 + i, seed=i,
                            **((kw or [{}] * n)[i])) for i in range(n)]
        try:
            for e in emus:
                e.start()
            yield emus
        finally:
            for e in emus:
                e.close()


def driver(emus: list[MtiEmulator], **cfg: Any) -> XsensXbus:
    return XsensXbus(XsensXbusConfig(ports=tuple(e.port for e in emus), **cfg),
                     clock=MonotonicClock(), name="imu")


def test_registered_as_xsens_xbus() -> None:
    assert get_backend("xsens.xbus") is XsensXbus


def test_configures_each_device_and_streams_mtdata2() -> None:
    with imus() as emus, driver(emus, rate_hz=200) as dev:
        assert [link.device_id for link in dev.links] == [0x03880200, 0x03880201, 0x03880202]
        assert dev.links[0].product_code == "MTi-300-2A8G4"
        for e in emus:
            assert e.state == "measurement"
            assert {d for d, _ in e.output_config} == {0x1020, 0x1060, 0x2010, 0x4020, 0x8020,
                                                        0xE020}
            assert (0x2010, 200) in e.output_config
            assert e.received[:2] == [MID.GoToConfig, MID.ReqDID]
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        f = dev.read()
        assert f.quat.shape == (3, 4) and f.acc.shape == (3, 3) and f.gyro.shape == (3, 3)
        assert f.segments == ("upper_arm", "forearm", "hand")
        np.testing.assert_allclose(np.linalg.norm(f.quat, axis=1), 1.0, atol=1e-6)
        # the emulator turns about the vertical at 0.5 rad/s: check against the device time
        for i, link in enumerate(dev.links):
            s = link.latest
            want_q, want_acc, want_gyro = spin_source()(s.t_device_s)
            np.testing.assert_allclose(s.quat, want_q, atol=2e-4)
            np.testing.assert_allclose(f.acc[i], (0, 0, 9.81), atol=1e-5)
            np.testing.assert_allclose(f.gyro[i], (0, 0, 0.5), atol=1e-6)
        c0 = f.counter.copy()
        wait_for(lambda: np.all(dev.read().counter != c0))


def test_waiting_until_every_imu_has_sent() -> None:
    with imus() as emus:
        emus[2].freeze()  # answers the handshake, never sends data
        with driver(emus) as dev:
            time.sleep(0.1)
            f = dev.read()
            assert f.stamp.status is Status.WAITING_FOR_FIRST_READ
            assert np.isnan(f.quat).all() and np.isnan(f.acc).all()
            with pytest.raises(StaleDataError):
                dev.read_latest(1.0)


def test_legacy_device_falls_back_to_mtdata() -> None:
    with imus(kw=[{}, {"legacy": True}, {}]) as emus, driver(emus) as dev:
        assert [link.legacy for link in dev.links] == [False, True, False]
        assert MID.SetOutputMode in emus[1].received
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        f = dev.read()
        np.testing.assert_allclose(f.acc[1], (0, 0, 9.81), atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(f.quat[1]), 1.0, atol=1e-6)


def test_refused_configuration_names_the_error() -> None:
    with imus(kw=[{"legacy": True}, {}, {}]) as emus:
        dev = driver(emus, legacy_fallback=False)
        with pytest.raises(DeviceFaultError, match="XRV_INVALIDMSG: message is invalid"):
            dev.open()
        assert dev.state is State.CLOSED


def test_go_to_config_while_the_device_streams() -> None:
    with imus(kw=[{"wakeup_window_s": 0.0}] * 3) as emus:
        wait_for(lambda: all(e.sent_data > 5 for e in emus))  # factory config streams
        with driver(emus) as dev:
            wait_for(lambda: dev.read().stamp.status is Status.OK)
            assert all(link.acked_config for link in dev.links)


def test_device_error_message_is_surfaced_with_its_meaning() -> None:
    with imus() as emus, driver(emus) as dev:
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        emus[2].inject_error(41)
        with pytest.raises(DeviceFaultError, match=r"hand.*XRV_DATAOVERFLOW.*baud rate"):
            wait_for(lambda: dev.read() is None)
        assert dev.state is State.ERROR
        dev.recover()
        wait_for(lambda: dev.read().stamp.status is Status.OK)


def test_non_fatal_device_errors_are_recorded() -> None:
    with imus() as emus, driver(emus, device_errors_fatal=False) as dev:
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        emus[0].inject_error(0x28, b"\x00\x00\x00\x01")
        wait_for(lambda: len(dev.device_errors) == 1)
        seg, code, text = dev.device_errors[0]
        assert (seg, code) == ("upper_arm", 40) and "XERR_ImcuTimeout" in text
        assert dev.read().stamp.status is Status.OK


def test_unplugged_port_is_a_device_io_error_and_recover_reconnects() -> None:
    with imus() as emus, driver(emus) as dev:
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        emus[1].unplug()
        with pytest.raises(DeviceIOError, match="forearm"):
            wait_for(lambda: dev.read() is None)
        assert dev.state is State.ERROR
        emus[1].replug()
        dev.recover()
        assert dev.state is State.INACTIVE
        wait_for(lambda: dev.read().stamp.status is Status.OK)


def test_missing_port_fails_open_with_device_io_error() -> None:
    with imus(n=2) as emus:
        dev = XsensXbus(XsensXbusConfig(ports=(emus[0].port, emus[1].port, emus[0].port + "x")))
        with pytest.raises(DeviceIOError, match="cannot open"):
            dev.open()


def test_garbage_corruption_and_extended_frames_on_the_line() -> None:
    kw = [{"garbage_prob": 0.3}, {"corrupt_prob": 0.2}, {"pad_to_extended": True}]
    with imus(kw=kw) as emus, driver(emus, rate_hz=100) as dev:
        wait_for(lambda: all(link.samples > 30 for link in dev.links))
        assert dev.links[0].parser.skipped_bytes > 0
        assert dev.links[1].parser.bad_checksums > 0
        f = dev.read()
        assert f.stamp.status is Status.OK
        np.testing.assert_allclose(np.linalg.norm(f.quat, axis=1), 1.0, atol=1e-6)


def test_one_silent_imu_makes_the_frame_stale() -> None:
    with imus() as emus, driver(emus) as dev:
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        dev.read_latest(0.5)
        emus[1].freeze()
        time.sleep(0.3)
        with pytest.raises(StaleDataError):
            dev.read_latest(0.1)
        assert dev.state is State.INACTIVE


def test_sim_imu_as_the_emulator_source() -> None:
    from tpc_hw.sim_backends.imu import SimImu

    sim = SimImu(None, clock=SimClock(), seed=2)
    sim.open()
    sim.set_angles(np.array([0.3, 0.2, -0.1, 1.0, 0.2, 0.1, -0.1]))
    want = sim.read().quat
    with imus(kw=[{"source": DeviceSource(sim, i)} for i in range(3)]) as emus, \
            driver(emus) as dev:
        wait_for(lambda: dev.read().stamp.status is Status.OK)
        got = dev.read().quat
        np.testing.assert_allclose(np.abs(np.sum(got * want, axis=1)), 1.0, atol=1e-6)
    sim.close()


def test_rig_table_parses_into_the_frozen_config() -> None:
    text = 'ports = ["/dev/ttyUSB3", "/dev/ttyUSB4", "/dev/ttyUSB5"]\nrate_hz = 200\n'
    cfg = parse_dataclass(XsensXbusConfig, tomllib.loads(text), source="rig.toml")
    assert cfg.ports[2] == "/dev/ttyUSB5" and cfg.rate_hz == 200
    with pytest.raises(ConfigError, match="rate_hz"):
        parse_dataclass(XsensXbusConfig, {"rate_hz": 5000}, source="rig.toml")
    with pytest.raises(ConfigError, match="distinct"):
        parse_dataclass(XsensXbusConfig, {"ports": ["a", "a", "b"]}, source="rig.toml")


def test_driver_frames_feed_the_teleoperation_angles() -> None:
    """The sim teacher's arm -> three emulated MTi -> pty -> driver -> N-pose calibration ->
    human arm angles: the angles the sim holds come back (float32 on the wire)."""
    from tpc_hw.sim_backends.imu import SimImu, SimImuConfig
    from tpc_hw.teleop.human_arm import NPoseCalibration

    clock = SimClock()
    cfg = SimImuConfig(heading_rad=0.7, orientation_noise_rad=0.0, heading_drift_rad_s=0.0,
                       heading_walk_rad_sqrt_s=0.0, mount_tilt_rad=0.2)
    sim = SimImu(cfg, clock=clock, seed=4)
    sim.open()
    sim.set_angles(np.zeros(7))  # N-pose
    with imus(kw=[{"source": DeviceSource(sim, i)} for i in range(3)]) as emus, \
            driver(emus) as dev:
        def fresh() -> np.ndarray:
            c0 = dev.read().counter.copy()
            wait_for(lambda: np.all(dev.read().counter != c0))
            return dev.read().quat

        wait_for(lambda: dev.read().stamp.status is Status.OK)
        cal = NPoseCalibration.from_npose(fresh(), heading_rad=0.7)
        target = np.array([0.6, 0.3, -0.2, 1.1, 0.4, 0.2, -0.1])
        sim.set_angles(target)
        clock.advance_s(0.02)  # the sim's next sample holds the new angles
        np.testing.assert_allclose(cal.angles(fresh()), target, atol=1e-4)
    sim.close()


def test_wakeup_at_power_up_is_acknowledged_during_the_handshake() -> None:
    from tpc_hw.drivers.xsens.device import MtiLink

    with tempfile.TemporaryDirectory(prefix="tpc-xsens-test-") as tmp:
        emu = MtiEmulator(os.path.join(tmp, "mti"))
        link = MtiLink(emu.port, clock=MonotonicClock(), name="mti")
        try:
            link.open()
            emu.start()  # powers up now: WakeUp reaches the open port
            wait_for(lambda: link._ser.in_waiting > 0)
            link.configure()
            assert MID.WakeUpAck in emu.received
            assert emu.received[:2] == [MID.WakeUpAck, MID.GoToConfig]
            assert emu.state == "measurement"
        finally:
            link.close()
            emu.close()
