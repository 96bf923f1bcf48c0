"""The touchpad backends end to end against their pty emulators (monotonic clock, real threads).

Waits are bounded polls for a condition (never timed asserts)."""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator

import numpy as np
import pytest

from tests.waits import wait_for
from tpc_hw.config import parse_rig
from tpc_hw.drivers.touchpad import evdev
from tpc_hw.drivers.touchpad.driver import (
    EvdevTouchpads,
    EvdevTouchpadsConfig,
    SerialTouchpads,
    SerialTouchpadsConfig,
)
from tpc_hw.errors import ConfigError, DeviceIOError
from tpc_hw.interfaces import State
from tpc_hw.samples import Status, TouchFrame
from tpc_hw.sim_backends.emulators.touchpad_evdev import TouchpadEvdevEmulator
from tpc_hw.sim_backends.emulators.touchpad_serial import TouchpadSerialEmulator

MODES = ("abs", "abs", "rel", "abs", "rel")


class Accum:
    """Sums the frames a device returns (du/dv are per read)."""

    def __init__(self, dev: EvdevTouchpads | SerialTouchpads) -> None:
        self.dev = dev
        self.du = np.zeros(5)
        self.dv = np.zeros(5)
        self.last: TouchFrame | None = None
        self.contact_seen = np.zeros(5, dtype=bool)

    def poll(self) -> TouchFrame:
        f = self.dev.read()
        if f.stamp.status is Status.OK:
            self.du += f.du
            self.dv += f.dv
            self.contact_seen |= f.contact
        self.last = f
        return f


@contextlib.contextmanager
def evdev_rig() -> Iterator[tuple[TouchpadEvdevEmulator, EvdevTouchpads]]:
    with tempfile.TemporaryDirectory() as d, TouchpadEvdevEmulator(d, MODES) as emu:
        dev = EvdevTouchpads(EvdevTouchpadsConfig(paths=emu.paths, modes=MODES,
                                                  scale_px=(1.0, 2.0, 1.0, 1.0, 0.5)))
        with dev:
            yield emu, dev


@contextlib.contextmanager
def serial_rig() -> Iterator[tuple[TouchpadSerialEmulator, SerialTouchpads]]:
    with (tempfile.TemporaryDirectory() as d, TouchpadSerialEmulator(d) as emu,
          SerialTouchpads(SerialTouchpadsConfig(port=emu.path)) as dev):
        yield emu, dev


def test_evdev_moves_only_the_touched_pads_in_their_direction_and_scale() -> None:
    with evdev_rig() as (emu, dev):
        acc = Accum(dev)
        wait_for(lambda: acc.poll().stamp.ok)
        emu.set_touch(1, True)
        emu.set_touch(4, True)
        wait_for(lambda: acc.poll().contact[1] and acc.last.contact[4])
        emu.move(1, 40, -30)  # abs pad, scale 2 px/count
        emu.move(4, -10, 6)   # rel pad, scale 0.5 px/count
        wait_for(lambda: (acc.poll(), acc.du[1] == 80 and acc.du[4] == -5)[1])
        assert acc.dv[1] == -60 and acc.dv[4] == 3
        assert np.all(acc.du[[0, 2, 3]] == 0) and np.all(acc.dv[[0, 2, 3]] == 0)
        emu.set_touch(1, False)
        wait_for(lambda: not acc.poll().contact[1])


def test_evdev_touch_down_elsewhere_is_not_a_jump() -> None:
    with evdev_rig() as (emu, dev):
        acc = Accum(dev)
        wait_for(lambda: acc.poll().stamp.ok)
        emu.set_touch(0, True, 100, 100)  # position changes in the touch-down frame: baseline
        wait_for(lambda: acc.poll().contact[0])
        emu.move(0, 5, 0)
        wait_for(lambda: (acc.poll(), acc.du[0] >= 5)[1])
        for _ in range(5):
            acc.poll()
        assert acc.du[0] == 5 and acc.dv[0] == 0


def test_evdev_garbage_and_syn_dropped_cost_no_later_motion() -> None:
    with evdev_rig() as (emu, dev):
        acc = Accum(dev)
        wait_for(lambda: acc.poll().stamp.ok)
        # one write, so no emulator frame lands between the garbage and the SYN_DROPPED
        dropped = evdev.encode_event(1.7e9, evdev.EV_SYN, evdev.SYN_DROPPED, 0)
        emu.write_raw(2, b"\x13garbage that is not an input_event \xff\xff\x7f" + dropped)
        dec = dev.decoders[2]
        wait_for(lambda: dec.n_errors >= 1 and dec.n_dropped_frames >= 1 and dec.in_sync)
        before = acc.du[2]
        emu.move(2, 7, 0)
        wait_for(lambda: (acc.poll(), acc.du[2] - before == 7)[1])
        assert dev.state is State.INACTIVE


def test_evdev_unplugged_pad_is_a_device_error_and_recover_reopens() -> None:
    with evdev_rig() as (emu, dev):
        wait_for(lambda: dev.read().stamp.ok)
        emu.unplug()
        with pytest.raises(DeviceIOError, match="T0|T1|T2|T3|T4"):
            wait_for(lambda: dev.read() is None)
        assert dev.state is State.ERROR
        dev.recover()
        wait_for(lambda: dev.read().stamp.ok)


def test_evdev_missing_node_fails_open_naming_the_path() -> None:
    with tempfile.TemporaryDirectory() as d:
        paths = tuple(f"{d}/absent{i}" for i in range(5))
        dev = EvdevTouchpads(EvdevTouchpadsConfig(paths=paths))
        with pytest.raises(DeviceIOError, match="absent0"):
            dev.open()
        assert dev.state is State.CLOSED


def test_serial_swipe_and_contact() -> None:
    with serial_rig() as (emu, dev):
        acc = Accum(dev)
        wait_for(lambda: acc.poll().stamp.ok)
        emu.set_touch(3, True)
        emu.move(3, -25, 12)
        wait_for(lambda: (acc.poll(), acc.du[3] == -25)[1])
        assert acc.dv[3] == 12 and acc.last.contact[3]
        assert np.all(acc.du[[0, 1, 2, 4]] == 0)


def test_serial_garbage_on_the_line_is_counted_and_skipped() -> None:
    with serial_rig() as (emu, dev):
        acc = Accum(dev)
        wait_for(lambda: acc.poll().stamp.ok)
        emu.write_raw(b"\xa5\x5a\x01\x02" + bytes(range(40)))
        wait_for(lambda: dev.decoder.n_errors >= 1)
        emu.move(0, 9, 0)
        wait_for(lambda: (acc.poll(), acc.du[0] == 9)[1])


def test_config_needs_five_pads_and_known_modes() -> None:
    with pytest.raises(ConfigError, match="5 values"):
        EvdevTouchpadsConfig(paths=("/a", "/b"))
    rig = {"devices": {"pads": {"backend": "touchpad.evdev", "modes": ["abs"] * 4 + ["bogus"],
                                "paths": [f"/dev/input/p{i}" for i in range(5)]}}}
    with pytest.raises(ConfigError, match="devices.pads.modes"):
        parse_rig(rig, source="rig.toml")
    ok = parse_rig({"devices": {"pads": {"backend": "touchpad.serial", "port": "/dev/ttyUSB3"}}})
    assert ok.devices["pads"].config.port == "/dev/ttyUSB3"


def test_evdev_event_codes_are_the_kernel_ones() -> None:
    # linux/input-event-codes.h
    assert (evdev.EV_SYN, evdev.EV_KEY, evdev.EV_REL, evdev.EV_ABS) == (0, 1, 2, 3)
    assert (evdev.SYN_REPORT, evdev.SYN_DROPPED, evdev.BTN_TOUCH) == (0, 3, 0x14A)


def test_idle_real_nodes_stay_fresh_by_heartbeat_and_unplug_is_seen(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A real /dev/input node is confirmed by EVIOCGVERSION every heartbeat_s, so an untouched
    pad is not stale; ENODEV from the ioctl (unplugged) is a DeviceIOError. The ptys stand in
    for nodes here by answering the ioctls."""
    import errno

    from tpc_hw.drivers.touchpad import driver

    calls: list[int] = []
    unplugged = {"now": False}

    def fake_ioctl(fd: int, request: int, arg: object = 0) -> object:
        calls.append(request)
        if unplugged["now"]:
            raise OSError(errno.ENODEV, "No such device")
        return arg

    monkeypatch.setattr(driver.fcntl, "ioctl", fake_ioctl)
    with tempfile.TemporaryDirectory() as d, TouchpadEvdevEmulator(d, MODES) as emu:
        emu.freeze()  # the pads never send an event
        cfg = EvdevTouchpadsConfig(paths=emu.paths, modes=MODES, heartbeat_s=0.01)
        with EvdevTouchpads(cfg) as dev:
            assert driver.EVIOCGRAB in calls  # grabbed, as configured
            wait_for(lambda: dev.read().stamp.ok)
            first = dev.read().stamp
            wait_for(lambda: dev.read().stamp.t_host_ns > first.t_host_ns)
            dev.read_latest(max_age_s=0.5)
            unplugged["now"] = True
            with pytest.raises(DeviceIOError, match="vanished"):
                wait_for(lambda: dev.read() is None)
