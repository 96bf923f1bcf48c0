"""Harness of ``icub.yarp_ft`` against the Python analogServer emulator (monotonic clock;
``freeze`` stops the publishing, ``break_`` drops every client connection and the server keeps
listening). ``sim.ft`` is in :mod:`tests.contract.harnesses.sim` with the other sims."""

from __future__ import annotations

from typing import Any

from tests.contract.harness import Emulated, Harness
from tpc_hw.clock import Clock
from tpc_hw.drivers.yarp.ft import IcubYarpFt, IcubYarpFtConfig
from tpc_hw.sim_backends.emulators.yarp_analog import YarpAnalogEmulator

PORT = "/icubSim/right_arm/analog:o"
EMULATED = Emulated()


def make_yarp(clock: Clock) -> Any:
    return EMULATED.device(
        YarpAnalogEmulator(PORT, values=[0.5, -1.0, 18.0, 0.01, -0.2, 0.03]),
        lambda emu: IcubYarpFt(IcubYarpFtConfig(name_server=f"{emu.host}:{emu.port}", port=PORT),
                               clock=clock, name="icub.yarp_ft"))


HARNESSES = [
    Harness(name="icub.yarp_ft", protocol="ft", make=make_yarp,
            freeze=lambda d: EMULATED.of(d).server.freeze(),
            break_=lambda d: EMULATED.of(d).server.drop_clients(), sample_period_s=0.02),
]
