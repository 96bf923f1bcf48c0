"""Harness for ``icub.yarp`` against the Python YARP emulator (name server + controlboard on
127.0.0.1, ephemeral ports), monotonic clock. ``freeze`` stops the board publishing
``/state:o``; ``break_`` drops every client connection (a crashed peer), the board keeps
listening so ``recover()`` reconnects."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any

from tests.contract.harness import Emulated, Harness
from tpc_hw.clock import Clock
from tpc_hw.drivers.yarp.controlboard import IcubYarpArm, IcubYarpArmConfig
from tpc_hw.sim_backends.emulators.yarp_controlboard import YarpEmulator

PREFIX = "/icubSim/right_arm"
Q0_DEG = [-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0] + [0.0] * 9
EMULATED = Emulated()


def make_yarp(clock: Clock, **board_kw: Any) -> contextlib.AbstractContextManager[IcubYarpArm]:
    return EMULATED.device(
        YarpEmulator(PREFIX, 16, q0_deg=Q0_DEG, **board_kw),
        lambda emu: IcubYarpArm(IcubYarpArmConfig(name_server=f"{emu.host}:{emu.port}",
                                                  prefix=PREFIX), clock=clock, name="icub.yarp"))


def emulator_of(dev: Any) -> YarpEmulator:
    return EMULATED.of(dev)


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


# -- the real YARP 3.5 peer ----------------------------------------------------------------------
# Only inside the loopback-only network namespace that tests/yarp_real/test_real_yarp.py makes
# (it sets TPC_HW_YARP_REAL_PEER=1); the peer is started once and stopped at exit.
REAL_NAME = "icub.yarp.real-3.5"
_REAL: dict[str, Any] = {}


def _real_peer() -> Any:
    if "peer" not in _REAL:
        import atexit

        from tests.yarp_real.peer import YarpPeer

        peer = YarpPeer(PREFIX).start()
        atexit.register(peer.stop)
        _REAL["peer"] = peer
    return _REAL["peer"]


@contextlib.contextmanager
def make_real(clock: Clock) -> Iterator[IcubYarpArm]:
    from tests.yarp_real.peer import NS_PORT

    peer = _real_peer()
    cfg = IcubYarpArmConfig(name_server=f"127.0.0.1:{NS_PORT}", prefix=PREFIX)
    dev = IcubYarpArm(cfg, clock=clock, name=REAL_NAME)
    try:
        yield dev
    finally:
        peer.unfreeze()
        dev.close()


if os.environ.get("TPC_HW_YARP_REAL_PEER") == "1":
    HARNESSES.append(Harness(
        name=REAL_NAME,
        protocol="arm",
        make=make_real,
        freeze=lambda dev: _real_peer().freeze(),
        break_=lambda dev: _real_peer().restart_device(),
        sample_period_s=0.03,
        first_sample_timeout_s=5.0,
        # a real board always streams (SIGSTOPped, it also stops answering open()'s RPCs): the
        # silent-peer case of this driver is its emulator's (``icub.yarp``)
        extra={"cannot_silence": True},
    ))
