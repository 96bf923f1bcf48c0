"""``icub.yarp_ft`` against the Python analogServer emulator (sim_backends/emulators/yarp_analog).

Waits are bounded polls on the wall clock (the emulator publishes every 10 ms).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator

import numpy as np
import pytest

from tests.yarp_real.real_checks import wait_for
from tpc_hw.config import build_device, parse_rig
from tpc_hw.drivers.yarp.ft import IcubYarpFt, IcubYarpFtConfig
from tpc_hw.errors import ConfigError, DeviceError, DeviceTimeoutError, StaleDataError
from tpc_hw.interfaces import State
from tpc_hw.kinds.force_torque import ForceTorque
from tpc_hw.samples import Status
from tpc_hw.sim_backends.emulators.yarp_analog import YarpAnalogEmulator

PORT = "/icubSim/right_arm/analog:o"
WRENCH = [1.5, -2.0, 9.25, 0.125, -0.25, 0.0625]


@pytest.fixture
def emu() -> Iterator[YarpAnalogEmulator]:
    with YarpAnalogEmulator(PORT, values=list(WRENCH)) as e:
        yield e


def _ft(emu: YarpAnalogEmulator, **kw: object) -> IcubYarpFt:
    return IcubYarpFt(IcubYarpFtConfig(name_server=f"127.0.0.1:{emu.port}", port=PORT, **kw))


def test_reads_the_six_values_as_force_and_torque_in_the_sensor_frame(emu) -> None:
    ft = _ft(emu)
    assert isinstance(ft, ForceTorque)
    with ft:
        wait_for(lambda: ft.read().stamp.ok)
        s = ft.read()
        t_wall = time.time()
    assert s.frame == "r_arm_ft"
    np.testing.assert_array_equal(s.force, WRENCH[:3])
    np.testing.assert_array_equal(s.torque, WRENCH[3:])
    assert s.stamp.t_device_s is not None and abs(s.stamp.t_device_s - t_wall) < 2.0
    assert s.stamp.seq >= 1  # the envelope's Stamp count


def test_before_the_first_message_the_sample_is_nan_and_waiting(emu) -> None:
    emu.server.freeze()
    ft = _ft(emu)
    with ft:
        s = ft.read()
    assert s.stamp.status is Status.WAITING_FOR_FIRST_READ
    assert np.all(np.isnan(s.force)) and np.all(np.isnan(s.torque))


def test_calibrate_offset_subtracts_the_still_wrench(emu) -> None:
    ft = _ft(emu)
    with ft:
        wait_for(lambda: ft.read().stamp.ok)
        off = ft.calibrate_offset(0.1)
        np.testing.assert_allclose(off, WRENCH)
        emu.server.set_values([w + d for w, d in zip(WRENCH, [3, 0, 0, 0, 0, 0.5], strict=True)])
        wait_for(lambda: ft.read().force[0] > 1.0)
        s = ft.read()
    np.testing.assert_allclose(s.force, [3.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.torque, [0.0, 0.0, 0.5], atol=1e-12)


@contextlib.contextmanager
def _silent_after_a_sample(emu: YarpAnalogEmulator, quiet_s: float) -> Iterator[IcubYarpFt]:
    """An open driver that has read an OK sample, its sensor then frozen for ``quiet_s``."""
    ft = _ft(emu)
    with ft:
        wait_for(lambda: ft.read().stamp.ok)
        emu.server.freeze()
        time.sleep(quiet_s)
        yield ft


def test_calibration_without_messages_times_out_and_keeps_the_old_offset(emu) -> None:
    with _silent_after_a_sample(emu, 0.05) as ft:
        with pytest.raises(DeviceTimeoutError):
            ft.calibrate_offset(0.1)
        np.testing.assert_array_equal(ft.offset, np.zeros(6))


def test_a_vector_of_the_wrong_size_is_counted_and_never_a_sample(emu) -> None:
    emu.server.set_values(WRENCH[:5])
    ft = _ft(emu)
    with ft:
        wait_for(lambda: ft.layout_errors >= 3)
        s = ft.read()
    assert s.stamp.status is Status.WAITING_FOR_FIRST_READ
    assert ft.messages == 0


def test_a_longer_vector_is_read_at_the_configured_index(emu) -> None:
    emu.server.set_values([99.0, *WRENCH, 98.0])
    ft = _ft(emu, vector_size=8, first=1)
    with ft:
        wait_for(lambda: ft.read().stamp.ok)
        np.testing.assert_array_equal(ft.read().wrench, WRENCH)


def test_a_non_finite_value_gives_a_partial_sample_that_read_latest_refuses(emu) -> None:
    emu.server.set_values([*WRENCH[:2], math.nan, *WRENCH[3:]])
    ft = _ft(emu)
    with ft:
        wait_for(lambda: ft.messages >= 2)
        assert ft.read().stamp.status is Status.PARTIAL
        with pytest.raises(StaleDataError):
            ft.read_latest(1.0)


def test_without_an_envelope_there_is_no_device_time(emu) -> None:
    emu.server.envelope = False
    ft = _ft(emu)
    with ft:
        wait_for(lambda: ft.read().stamp.ok)
        assert ft.read().stamp.t_device_s is None


def test_a_frozen_sensor_goes_stale(emu) -> None:
    with _silent_after_a_sample(emu, 0.1) as ft, pytest.raises(StaleDataError):
        ft.read_latest(0.05)


def test_a_dropped_connection_is_an_error_and_recover_reconnects(emu) -> None:
    ft = _ft(emu)
    with ft:
        wait_for(lambda: ft.read().stamp.ok)
        emu.server.drop_clients()

        def failed() -> bool:
            try:
                ft.read()
            except DeviceError:
                return True
            return False

        wait_for(failed)
        assert ft.state is State.ERROR
        ft.recover()
        n = ft.messages
        wait_for(lambda: ft.messages > n)
        assert ft.read().stamp.ok


def test_an_unregistered_port_fails_open(emu) -> None:
    ft = IcubYarpFt(IcubYarpFtConfig(name_server=f"127.0.0.1:{emu.port}",
                                     port="/icub/left_arm/analog:o"))
    with pytest.raises(DeviceError, match="not registered"):
        ft.open()
    assert ft.state is State.CLOSED


@pytest.mark.parametrize(("table", "key"), [
    ({"port": "icub/right_arm/analog:o"}, "port"),
    ({"name_server": "localhost"}, "name_server"),
    ({"vector_size": 6, "first": 1}, "first"),
])
def test_rig_errors_name_the_key(table: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=f"lab.toml: key 'devices.ft': {key}: "):
        parse_rig({"devices": {"ft": {"backend": "icub.yarp_ft", **table}}}, source="lab.toml")


def test_rig_builds_the_backend_for_the_ft_protocol() -> None:
    rig = parse_rig({"devices": {"ft": {"backend": "icub.yarp_ft", "side": "left"}}})
    assert rig.devices["ft"].protocol == "ft"
    dev = build_device(rig.devices["ft"], None)
    assert isinstance(dev, IcubYarpFt) and dev.frame == "l_arm_ft"
