"""Harness for ``icub.yarp`` against the Python YARP emulator (name server + controlboard on
127.0.0.1, ephemeral ports), monotonic clock. ``freeze`` stops the board publishing
``/state:o``; ``break_`` drops every client connection (a crashed peer), the board keeps
listening so ``recover()`` reconnects."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from tpc_hw.drivers.yarp.controlboard import IcubYarpArm, IcubYarpArmConfig
from tpc_hw.sim_backends.emulators.yarp_controlboard import YarpEmulator

from tests.contract.harness import Harness
from tpc_hw.clock import Clock

PREFIX = "/icubSim/right_arm"
Q0_DEG = [-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0] + [0.0] * 9
_EMULATORS: dict[int, YarpEmulator] = {}


@contextlib.contextmanager
def make_yarp(clock: Clock, **board_kw: Any) -> Iterator[IcubYarpArm]:
    with YarpEmulator(PREFIX, 16, q0_deg=Q0_DEG, **board_kw) as emu:
        cfg = IcubYarpArmConfig(name_server=f"{emu.host}:{emu.port}", prefix=PREFIX)
        dev = IcubYarpArm(cfg, clock=clock, name="icub.yarp")
        _EMULATORS[id(dev)] = emu
        try:
            yield dev
        finally:
            dev.close()
            del _EMULATORS[id(dev)]


def emulator_of(dev: Any) -> YarpEmulator:
    return _EMULATORS[id(dev)]


HARNESSES = [
    Harness(
        name="icub.yarp",
        protocol="arm",
        make=make_yarp,
        freeze=lambda dev: emulator_of(dev).board.freeze(),
        break_=lambda dev: emulator_of(dev).board.drop_clients(),
        sample_period_s=0.02,
    )
]
