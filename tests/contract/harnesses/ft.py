"""Harnesses for the FT kind: ``sim.ft`` (simulated clock, SimDevice fault knobs) and
``icub.yarp_ft`` against the Python analogServer emulator (monotonic clock; ``freeze`` stops
the publishing, ``break_`` drops every client connection and the server keeps listening)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from tests.contract.harness import Harness, sim_advance
from tpc_hw.clock import Clock, SimClock
from tpc_hw.drivers.yarp.ft import IcubYarpFt, IcubYarpFtConfig
from tpc_hw.sim_backends.base import FaultConfig
from tpc_hw.sim_backends.emulators.yarp_analog import YarpAnalogEmulator
from tpc_hw.sim_backends.ft import SimForceTorque

PORT = "/icubSim/right_arm/analog:o"
_EMULATORS: dict[int, YarpAnalogEmulator] = {}


@contextlib.contextmanager
def make_sim(clock: Clock) -> Iterator[SimForceTorque]:
    yield SimForceTorque(None, clock=clock, name="sim.ft", seed=7)


@contextlib.contextmanager
def make_yarp(clock: Clock) -> Iterator[IcubYarpFt]:
    with YarpAnalogEmulator(PORT, values=[0.5, -1.0, 18.0, 0.01, -0.2, 0.03]) as emu:
        dev = IcubYarpFt(IcubYarpFtConfig(name_server=f"{emu.host}:{emu.port}", port=PORT),
                         clock=clock, name="icub.yarp_ft")
        _EMULATORS[id(dev)] = emu
        try:
            yield dev
        finally:
            dev.close()
            del _EMULATORS[id(dev)]


def _emu(dev: Any) -> YarpAnalogEmulator:
    return _EMULATORS[id(dev)]


HARNESSES = [
    Harness(name="sim.ft", protocol="ft", make=make_sim, freeze=lambda d: d.freeze_now(),
            break_=lambda d: d.set_faults(FaultConfig(fail_on_read=1)),
            clock_factory=SimClock, advance=sim_advance, sample_period_s=0.05),
    Harness(name="icub.yarp_ft", protocol="ft", make=make_yarp,
            freeze=lambda d: _emu(d).server.freeze(),
            break_=lambda d: _emu(d).server.drop_clients(), sample_period_s=0.02),
]
