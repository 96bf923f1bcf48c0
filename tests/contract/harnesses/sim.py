"""Harnesses for the simulated backends: simulated clock, faults through SimDevice knobs."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from tests.contract.harness import Harness, sim_advance
from tpc_hw.clock import Clock, SimClock
from tpc_hw.registry import backend_names, get_backend
from tpc_hw.sim_backends.base import FaultConfig


def _maker(backend: str, faults: FaultConfig | None = None) -> Any:
    @contextlib.contextmanager
    def make(clock: Clock) -> Iterator[Any]:
        cls = get_backend(backend)
        config = cls.config_class(faults=faults) if faults is not None else None
        yield cls(config, clock=clock, name=backend, seed=7)

    return make


SIM_BACKENDS = {name: get_backend(name).protocol for name in sorted(backend_names())
                if name.startswith("sim.")}
"""Every registered ``sim.*`` backend -> its protocol (a new kind's sim backend is covered by
its registry entry alone)."""

SILENT = FaultConfig(drop_prob=1.0)
"""Every sample lost: a sim device that never has data (the contract's silent device)."""


def _freeze(dev: Any) -> None:
    dev.freeze_now()


def _break(dev: Any) -> None:
    dev.set_faults(FaultConfig(fail_on_read=1))


HARNESSES = [
    Harness(
        name=backend,
        protocol=protocol,
        make=_maker(backend),
        make_silent=_maker(backend, SILENT),
        freeze=_freeze,
        break_=_break,
        clock_factory=SimClock,
        advance=sim_advance,
        sample_period_s=0.05,
    )
    for backend, protocol in SIM_BACKENDS.items()
]
