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

from tests.contract.harness import Emulated, Harness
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
EMULATED = Emulated()


@contextlib.contextmanager
def _in_tmp(emulator: Any, *args: Any) -> Iterator[Any]:
    """``emulator(tmp_dir, *args)`` entered, its files in a fresh temporary folder."""
    with tempfile.TemporaryDirectory() as d, emulator(d, *args) as emu:
        yield emu


def make_evdev(clock: Clock) -> contextlib.AbstractContextManager[EvdevTouchpads]:
    return EMULATED.device(_in_tmp(TouchpadEvdevEmulator, MODES), lambda emu: EvdevTouchpads(
        EvdevTouchpadsConfig(paths=emu.paths, modes=MODES), clock=clock, name="touchpad.evdev"))


def make_serial(clock: Clock) -> contextlib.AbstractContextManager[SerialTouchpads]:
    return EMULATED.device(_in_tmp(TouchpadSerialEmulator), lambda emu: SerialTouchpads(
        SerialTouchpadsConfig(port=emu.path), clock=clock, name="touchpad.serial"))


def emulator_of(dev: Any) -> Any:
    return EMULATED.of(dev)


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
