"""``roboskin.can`` end to end: the real driver on a python-can virtual bus against the
emulated boards (written from the protocol reference, not from the driver's codec)."""

from __future__ import annotations

import contextlib
import itertools
import os
import time
import tomllib
from collections.abc import Iterator
from typing import Any

import can
import numpy as np
import pytest

from tpc_hw.clock import MonotonicClock, SimClock
from tpc_hw.config import parse_dataclass
from tpc_hw.drivers.roboskin import BoardConfig, CompensationConfig, RoboskinCan, RoboskinCanConfig
from tpc_hw.drivers.roboskin.codec import SkinDecoder
from tpc_hw.errors import ConfigError, DeviceIOError
from tpc_hw.interfaces import State
from tpc_hw.registry import get_backend
from tpc_hw.samples import Status
from tpc_hw.sim_backends.emulators.roboskin_board import (
    DeviceSource,
    PatternSource,
    SkinBoardEmulator,
)

_n = itertools.count()
BOARDS = (
    BoardConfig(address=8, triangles=(0, 1, 2), period_ms=50),
    BoardConfig(address=9, triangles=(3, 5), period_ms=50, skin_type=2),
)


def _channel() -> str:
    return f"test-skin-{os.getpid()}-{next(_n)}"


class Rig:
    """Driver (monotonic clock) + emulator on one virtual channel. The emulated boards run on
    their own time ``t`` (s), stepped by the test; the frames carry it as their timestamp, and
    the driver pairs halves and runs the drift compensation on frame timestamps, so 40 s of
    bus time cost a fraction of a second. ``sim_clock``: also advance this clock (a sim
    device feeding the emulator)."""

    def __init__(self, dev: RoboskinCan, emu: SkinBoardEmulator,
                 sim_clock: SimClock | None = None) -> None:
        self.dev, self.emu, self.sim_clock = dev, emu, sim_clock
        self.t = 1.0

    def step(self, seconds: float, dt: float = 0.05) -> None:
        for _ in range(max(1, round(seconds / dt))):
            self.t += dt
            if self.sim_clock is not None:
                self.sim_clock.advance_s(dt)
            stats = self.dev.decoder.stats
            target = stats.frames + self.emu.pump(self.t)
            deadline = time.monotonic() + 5.0
            while stats.frames < target and time.monotonic() < deadline:
                time.sleep(0.0005)
            assert stats.frames == target, "the driver did not receive every frame"


@contextlib.contextmanager
def rig(boards: tuple[BoardConfig, ...] = BOARDS, present: dict[int, Any] | None = None,
        calibration_s: float = 0.2, **emu_kw: Any) -> Iterator[Rig]:
    ch = _channel()
    emu = SkinBoardEmulator(ch, present or {8: range(16), 9: range(16)}, **emu_kw)
    cfg = RoboskinCanConfig(channel=ch, boards=boards,
                            compensation=CompensationConfig(calibration_s=calibration_s))
    dev = RoboskinCan(cfg, clock=MonotonicClock())
    try:
        dev.open()
        yield Rig(dev, emu)
    finally:
        dev.close()
        emu.close()


def test_registered_as_roboskin_can() -> None:
    assert get_backend("roboskin.can") is RoboskinCan


def test_open_configures_the_boards_as_in_the_rig() -> None:
    with rig() as r:
        r.emu.poll_commands()
        b8, b9 = r.emu.boards[8], r.emu.boards[9]
        assert b8.streaming and b9.streaming
        assert b8.enabled == {0, 1, 2} and b9.enabled == {3, 5}
        assert (b8.period_ms, b8.no_load, b8.skin_type) == (50, 240, 0)
        assert b9.skin_type == 2 and b8.shift == 2 and b8.cdc[0] == 0x2200
        assert r.emu.rejected_commands == 0


def test_waiting_until_the_first_triangle_then_values_in_the_right_rows() -> None:
    src = PatternSource(no_load=240)
    with rig(source=src) as r:
        first = r.dev.read()
        assert first.stamp.status is Status.WAITING_FOR_FIRST_READ
        assert np.isnan(first.pressure).all() and not first.valid.any()
        r.step(0.5)
        src.press(9, 5, taxels=(0, 3, 11), depth=70, t0=r.t)
        r.step(0.3)
        f = r.dev.read()
        assert f.stamp.status is Status.OK
        assert f.stamp.t_host_ns <= r.dev.clock.now_ns()
        assert f.stamp.t_device_s == pytest.approx(r.t)  # bus time of the newest triangle
        ids = f.taxel_ids
        assert ids.shape == (60, 3) and ids.tolist() == r.dev.taxel_ids.tolist()
        pressed = (ids[:, 0] == 9) & (ids[:, 1] == 5) & np.isin(ids[:, 2], (0, 3, 11))
        assert np.all(f.raw[pressed] == 170) and np.all(f.raw[~pressed] == 240)
        assert np.all(f.pressure[pressed] > 60) and np.all(f.pressure[~pressed] == 0)


def test_invalid_taxels_not_connected_out_of_range_and_thermal_pads() -> None:
    with rig(present={8: {0, 1}, 9: range(16)}, out_of_range={(9, 3, 4)}) as r:
        r.step(0.3)
        f = r.dev.read()
        ids = f.taxel_ids
        not_connected = (ids[:, 0] == 8) & (ids[:, 1] == 2)
        thermal = (ids[:, 0] == 8) & np.isin(ids[:, 2], (6, 10))  # skin type 0 board only
        stuck = (ids[:, 0] == 9) & (ids[:, 1] == 3) & (ids[:, 2] == 4)
        np.testing.assert_array_equal(f.valid, ~(not_connected | thermal | stuck))
        assert np.all(f.pressure[~f.valid] == 0)


def test_a_board_that_goes_silent_becomes_invalid() -> None:
    with rig() as r:
        r.step(0.3)
        assert r.dev.read().valid[r.dev.taxel_ids[:, 0] == 9].any()
        r.emu.boards[9].streaming = False  # board 9 stops (power, cable), board 8 goes on
        r.step(1.0)
        f = r.dev.read()
        board9 = f.taxel_ids[:, 0] == 9
        assert not f.valid[board9].any() and np.all(f.pressure[board9] == 0)
        assert f.valid[~board9].sum() == 3 * 10  # board 8: 3 triangles minus thermal pads


def test_lossy_bus_with_duplicates_and_swapped_halves_never_mixes_cycles() -> None:
    """Every decoded triangle has both halves from one cycle, on a bus that drops, duplicates
    and reorders frames (the pattern writes the cycle number into every taxel)."""

    def cycle_source(board: int, tri: int, t: float) -> list[int]:
        return [int(round(t / 0.05)) % 200 + 20] * 12

    ch = _channel()
    emu = SkinBoardEmulator(ch, {8: range(16)}, source=cycle_source, seed=5,
                            drop_prob=0.15, dup_prob=0.15, swap_prob=0.5)
    listener = can.Bus(interface="virtual", channel=ch)
    host = can.Bus(interface="virtual", channel=ch)
    try:
        from tpc_hw.drivers.roboskin.config import set_brd_cfg, set_triang_cfg, set_txmode

        for aid, data in (set_brd_cfg(8, 0, 50, 240), set_triang_cfg(8, 0, 7, 2, True, 0x2200),
                          set_txmode(8, True)):
            host.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False))
        t = 0.0
        for _ in range(100):
            t += 0.05
            emu.pump(t)
        dec = SkinDecoder({8: range(8)}, max_pair_gap=0.02)
        updates = []
        while (msg := listener.recv(0.0)) is not None:
            if msg.arbitration_id >> 8 == 4:
                u = dec.feed_message(msg)
                if u is not None:
                    updates.append(u)
        assert len(updates) > 400  # of 800 triangle cycles, most survive
        for u in updates:
            assert len(set(u.values)) == 1
            assert u.values[0] == int(round(u.t / 0.05)) % 200 + 20
        assert dec.stats.duplicates > 0 and dec.stats.lost_halves > 0
    finally:
        listener.shutdown()
        host.shutdown()
        emu.close()


def test_drift_is_compensated_and_a_touch_still_shows() -> None:
    src = PatternSource(no_load=240, drift_per_s=0.25)
    with rig(source=src, calibration_s=0.5) as r:
        r.step(1.0, dt=0.25)
        assert not r.dev.calibrating
        r.step(40.0, dt=0.25)
        f = r.dev.read()
        ids = f.taxel_ids
        assert np.all(f.raw[f.valid] <= 230)  # 10 counts of drift: would look like a touch
        assert np.all(r.dev.drift[f.valid] > 7)
        assert np.all(f.pressure[f.valid] < 4)
        src.press(8, 1, taxels=tuple(range(12)), depth=50, t0=r.t)
        r.step(0.3)
        f = r.dev.read()
        touched = (ids[:, 0] == 8) & (ids[:, 1] == 1) & f.valid
        assert np.all(f.pressure[touched] > 45)
        assert np.all(f.pressure[f.valid & ~touched] < 4)


def test_calibrate_baseline_restarts_calibration() -> None:
    src = PatternSource(no_load=240)
    with rig(source=src) as r:
        r.step(0.5)
        src.no_load = 200  # a new rest level, as after re-mounting the patch
        r.step(0.2)
        assert r.dev.read().pressure[r.dev.read().valid].min() > 30
        r.dev.calibrate_baseline(0.5, wait=False)
        assert r.dev.calibrating
        r.step(1.0)
        assert not r.dev.calibrating
        f = r.dev.read()
        assert np.all(f.pressure[f.valid] == 0)


def test_a_vanished_bus_is_a_device_io_error_and_recover_reconnects() -> None:
    with rig() as r:
        r.step(0.2)
        r.dev.bus.shutdown()  # the adapter goes away under the driver
        deadline = time.monotonic() + 5
        with pytest.raises(DeviceIOError, match="CAN bus failed"):
            while time.monotonic() < deadline:
                r.dev.read()
                time.sleep(0.01)
        assert r.dev.state is State.ERROR
        r.dev.recover()
        assert r.dev.state is State.INACTIVE
        before = r.dev.read().stamp.seq
        r.step(0.2)
        assert r.dev.read().stamp.seq > before


def test_foreign_and_malformed_frames_on_the_bus_are_survived() -> None:
    with rig() as r:
        r.step(0.2)
        other = can.Bus(interface="virtual", channel=r.dev.config.channel)
        try:
            for msg in (
                can.Message(arbitration_id=0x581, data=bytes(6), is_extended_id=False),  # acc
                can.Message(arbitration_id=0x480, data=b"\x40\x01", is_extended_id=False),
                can.Message(arbitration_id=0x480, data=bytes(8), is_extended_id=True),
            ):
                other.send(msg)
            wait = time.monotonic() + 5
            while r.dev.protocol_errors < 1 and time.monotonic() < wait:
                time.sleep(0.005)
        finally:
            other.shutdown()
        assert r.dev.protocol_errors == 1  # the short skin frame; the others never reach Python
        r.step(0.2)
        f = r.dev.read()
        assert r.dev.state is State.INACTIVE and f.stamp.status is Status.OK
        assert np.all(f.raw == 240)  # the pattern's rest level, untouched by the junk


def test_close_stops_the_boards() -> None:
    with rig() as r:
        r.dev.close()
        r.emu.poll_commands()
        assert not any(b.streaming for b in r.emu.boards.values())


def test_unknown_interface_is_a_device_io_error() -> None:
    dev = RoboskinCan(RoboskinCanConfig(interface="no-such-interface", channel="x"))
    with pytest.raises(DeviceIOError, match="no-such-interface"):
        dev.open()
    assert dev.state is State.CLOSED


def test_rig_table_parses_into_the_frozen_config() -> None:
    text = """
        interface = "socketcan"
        channel = "can0"
        [[boards]]
        address = 14
        triangles = [0, 1, 2, 3, 4]
        skin_type = 1
        [[boards]]
        address = 13
        [compensation]
        add_threshold = 7.0
        smooth_filter = true
    """
    cfg = parse_dataclass(RoboskinCanConfig, tomllib.loads(text), source="rig.toml",
                          prefix="devices.skin")
    assert cfg.interface == "socketcan" and cfg.boards[0].skin_type == 1
    assert cfg.boards[1].triangles == tuple(range(16))
    assert cfg.compensation.add_threshold == 7.0 and cfg.compensation.smooth_filter
    with pytest.raises(ConfigError, match="address"):
        parse_dataclass(RoboskinCanConfig, {"boards": [{"address": 15}]}, source="rig.toml")
    with pytest.raises(ConfigError, match="distinct"):
        parse_dataclass(RoboskinCanConfig, {"boards": [{"address": 3}, {"address": 3}]})


def test_emulator_driven_by_the_sim_skin_delivers_its_bytes() -> None:
    from tpc_hw.sim_backends.skin import SimSkin

    clock = SimClock()
    sim = SimSkin(None, clock=clock, seed=1)
    sim.open()
    ch = _channel()
    emu = SkinBoardEmulator(ch, {8: range(16), 9: range(16)}, source=DeviceSource(sim))
    dev = RoboskinCan(RoboskinCanConfig(channel=ch), clock=MonotonicClock())  # the sim's patch
    try:
        dev.open()
        r = Rig(dev, emu, sim_clock=clock)
        sim.press(sim.layout[40], force_n=3.0, radius_m=0.01, duration_s=5.0)
        r.step(0.5)
        f = dev.read()
        np.testing.assert_array_equal(f.taxel_ids, sim.taxel_ids)
        np.testing.assert_array_equal(f.raw, sim.read().raw)
        assert f.raw.min() < 200  # the press is visible on the wire
    finally:
        dev.close()
        emu.close()
        sim.close()
