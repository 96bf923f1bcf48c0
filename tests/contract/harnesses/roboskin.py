"""Harness of ``roboskin.can``: the real driver on a python-can virtual bus against emulated
skin boards (``sim_backends/emulators/roboskin_board.py``), on the monotonic clock.

``freeze``: the boards stop sending. ``break_``: the driver's bus is shut down under it (as an
unplugged adapter); ``recover()`` opens a new bus on the same channel.
"""

from __future__ import annotations

import contextlib
import itertools
import os
from collections.abc import Iterator
from typing import Any

from tests.contract.harness import Harness
from tpc_hw.clock import Clock
from tpc_hw.drivers.roboskin import BoardConfig, CompensationConfig, RoboskinCan, RoboskinCanConfig
from tpc_hw.sim_backends.emulators.roboskin_board import SkinBoardEmulator

_counter = itertools.count()


@contextlib.contextmanager
def make(clock: Clock) -> Iterator[Any]:
    channel = f"contract-skin-{os.getpid()}-{next(_counter)}"
    cfg = RoboskinCanConfig(
        channel=channel,
        boards=(
            BoardConfig(address=8, triangles=(0, 1, 2), period_ms=20),
            BoardConfig(address=9, triangles=(0, 4), period_ms=20),
        ),
        compensation=CompensationConfig(calibration_s=0.1),
    )
    emulator = SkinBoardEmulator(channel, {8: range(16), 9: range(16)})
    emulator.start()
    dev = RoboskinCan(cfg, clock=clock, name="roboskin.can")
    dev._harness_emulator = emulator  # type: ignore[attr-defined]
    try:
        yield dev
    finally:
        dev.close()
        emulator.close()


def _freeze(dev: Any) -> None:
    dev._harness_emulator.freeze()


def _break(dev: Any) -> None:
    dev.bus.shutdown()


HARNESSES = [
    Harness(
        name="roboskin.can",
        protocol="skin",
        make=make,
        freeze=_freeze,
        break_=_break,
        sample_period_s=0.05,
        stale_after_s=0.3,
    )
]
