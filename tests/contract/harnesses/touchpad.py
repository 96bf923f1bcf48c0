"""Harnesses for the real touchpad drivers, each against its wire-level emulator on ptys.

Monotonic clock (real I/O threads). ``freeze`` stops the emulator writing; ``break_`` unplugs it
(the master ends close, the driver's next reads fail) and re-creates the device behind the same
paths so that ``recover()`` finds it again.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from typing import Any

from tests.contract.harness import Harness
from tpc_hw.clock import Clock
from tpc_hw.drivers.touchpad.driver import (
    EvdevTouchpads,
    EvdevTouchpadsConfig,
    SerialTouchpads,
    SerialTouchpadsConfig,
)
from tpc_hw.sim_backends.emulators.touchpad_evdev import TouchpadEvdevEmulator
from tpc_hw.sim_backends.emulators.touchpad_serial import TouchpadSerialEmulator

MODES = ("abs", "abs", "abs", "abs", "rel")
_EMULATORS: dict[int, Any] = {}


@contextlib.contextmanager
def make_evdev(clock: Clock) -> Iterator[EvdevTouchpads]:
    with tempfile.TemporaryDirectory() as d, TouchpadEvdevEmulator(d, MODES) as emu:
        dev = EvdevTouchpads(EvdevTouchpadsConfig(paths=emu.paths, modes=MODES), clock=clock,
                             name="touchpad.evdev")
        _EMULATORS[id(dev)] = emu
        try:
            yield dev
        finally:
            dev.close()
            del _EMULATORS[id(dev)]


@contextlib.contextmanager
def make_serial(clock: Clock) -> Iterator[SerialTouchpads]:
    with tempfile.TemporaryDirectory() as d, TouchpadSerialEmulator(d) as emu:
        dev = SerialTouchpads(SerialTouchpadsConfig(port=emu.path), clock=clock,
                              name="touchpad.serial")
        _EMULATORS[id(dev)] = emu
        try:
            yield dev
        finally:
            dev.close()
            del _EMULATORS[id(dev)]


def emulator_of(dev: Any) -> Any:
    return _EMULATORS[id(dev)]


HARNESSES = [
    Harness(
        name=name,
        protocol="touchpads",
        make=make,
        freeze=lambda dev: emulator_of(dev).freeze(),
        break_=lambda dev: emulator_of(dev).unplug(),
        sample_period_s=0.02,
    )
    for name, make in (("touchpad.evdev", make_evdev), ("touchpad.serial", make_serial))
]
