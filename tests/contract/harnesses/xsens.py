"""Harness of ``xsens.xbus``: the real driver on three ptys, each with an emulated MTi
(``sim_backends/emulators/xsens_mti.py``), on the monotonic clock.

``freeze``: the MTi stop sending. ``break_``: the upper-arm MTi is unplugged (its pty vanishes)
and plugged in again behind the same port link, so ``recover()`` can reconnect.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from typing import Any

from tests.contract.harness import Harness
from tpc_hw.clock import Clock
from tpc_hw.drivers.xsens import XsensXbus, XsensXbusConfig
from tpc_hw.sim_backends.emulators.xsens_mti import MtiEmulator


@contextlib.contextmanager
def make(clock: Clock) -> Iterator[Any]:
    with tempfile.TemporaryDirectory(prefix="tpc-xsens-") as tmp:
        emulators = [MtiEmulator(os.path.join(tmp, f"mti{i}"), device_id=0x03880100 + i, seed=i)
                     for i in range(3)]
        for e in emulators:
            e.start()
        cfg = XsensXbusConfig(ports=tuple(e.port for e in emulators), rate_hz=100)
        dev = XsensXbus(cfg, clock=clock, name="xsens.xbus")
        dev._harness_emulators = emulators  # type: ignore[attr-defined]
        try:
            yield dev
        finally:
            dev.close()
            for e in emulators:
                e.close()


def _freeze(dev: Any) -> None:
    for e in dev._harness_emulators:
        e.freeze()


def _break(dev: Any) -> None:
    emulator = dev._harness_emulators[0]
    emulator.unplug()
    emulator.replug()


HARNESSES = [
    Harness(
        name="xsens.xbus",
        protocol="imu",
        make=make,
        freeze=_freeze,
        break_=_break,
        sample_period_s=0.03,
        stale_after_s=0.3,
    )
]
