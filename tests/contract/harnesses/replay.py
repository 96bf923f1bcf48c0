"""Harnesses for the ``replay`` backend: a 2 s recording of a sim device of every kind, looped,
on a SimClock. A replayed arm cannot be commanded (``extra["commandable"]`` False): of the arm
contract it takes only the refusal of bad commands. A replay never waits for data
(``extra["never_waits"]``): its first read, at open, is the recording's first sample."""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tests.contract.harness import Harness, sim_advance
from tests.recording.helpers import record_sim
from tpc_hw.clock import Clock, SimClock
from tpc_hw.kinds import all_kinds
from tpc_hw.recording.replay import ReplayConfig, ReplayDevice


def _maker(protocol: str) -> Any:
    @contextlib.contextmanager
    def make(clock: Clock) -> Iterator[Any]:
        with tempfile.TemporaryDirectory(prefix="tpc-replay-") as tmp:
            path = Path(tmp) / "rec.mcap"
            record_sim(path, protocol)
            cfg = ReplayConfig(protocol=protocol, path=str(path), device=protocol, loop=True)
            dev = ReplayDevice(cfg, clock=clock, name="replay")
            try:
                yield dev
            finally:
                dev.close()

    return make


HARNESSES = [
    Harness(
        name="replay",
        protocol=protocol,
        make=_maker(protocol),
        freeze=lambda dev: dev.freeze_now(),
        break_=lambda dev: dev.inject_fault(),
        clock_factory=SimClock,
        advance=sim_advance,
        sample_period_s=0.05,
        extra={"commandable": protocol != "arm", "never_waits": True},
    )
    for protocol in sorted(all_kinds())
]
