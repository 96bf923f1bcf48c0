"""What the contract suite needs from a backend to test it.

A harness builds an unopened device of one backend, with whatever it needs running behind it
(nothing for sim devices; an emulator for a real driver; a daemon for a remote proxy), and knows
how to let time pass, how to make the device hang (``freeze``) and how to make its next read fail
(``break_``). Every harness module in ``tests/contract/harnesses/`` exposes ``HARNESSES``.
"""

from __future__ import annotations

import contextlib
import importlib
import pkgutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from tpc_hw.clock import Clock, MonotonicClock, SimClock


def real_time_advance(clock: Clock, seconds: float) -> None:
    time.sleep(seconds)


def sim_advance(clock: Clock, seconds: float) -> None:
    assert isinstance(clock, SimClock)
    clock.advance_s(seconds)


@dataclass
class Harness:
    name: str
    """Backend name as registered (e.g. ``sim.arm``); the test id."""
    protocol: str
    make: Callable[[Clock], contextlib.AbstractContextManager[Any]]
    """``make(clock)``: a context manager yielding an unopened device on ``clock``."""
    freeze: Callable[[Any], None]
    break_: Callable[[Any], None]
    clock_factory: Callable[[], Clock] = MonotonicClock
    advance: Callable[[Clock, float], None] = real_time_advance
    sample_period_s: float = 0.01
    """A time after which a fresh sample is surely available (the device's period, margin)."""
    first_sample_timeout_s: float = 2.0
    stale_after_s: float = 0.5
    """After ``freeze``, ``read_latest(max_age)`` must raise once this much time has passed."""
    extra: dict[str, Any] = field(default_factory=dict)
    make_silent: Callable[[Clock], contextlib.AbstractContextManager[Any]] | None = None
    """Like ``make``, but the device never receives data once open; ``None``: ``make``, then
    ``freeze`` before ``open()`` (a peer that never sends)."""

    @contextlib.contextmanager
    def silent(self, clock: Clock) -> Iterator[Any]:
        """An unopened device that will have no data after ``open()`` (``make_silent``)."""
        if self.make_silent is not None:
            with self.make_silent(clock) as dev:
                yield dev
            return
        with self.make(clock) as dev:
            self.freeze(dev)
            yield dev

    @contextlib.contextmanager
    def opened(self) -> Iterator[tuple[Any, Clock]]:
        clock = self.clock_factory()
        with self.make(clock) as dev:
            try:
                dev.open()
                yield dev, clock
            finally:
                dev.close()

    def wait_first_sample(self, dev: Any, clock: Clock) -> Any:
        """Advance time until the device has produced a sample with status OK (bounded)."""
        from tpc_hw.samples import Status

        waited = 0.0
        step = max(self.sample_period_s, 0.005)
        while waited <= self.first_sample_timeout_s:
            sample = dev.read()
            if sample.stamp.status is Status.OK:
                return sample
            self.advance(clock, step)
            waited += step
        raise AssertionError(f"{self.name}: no OK sample within {self.first_sample_timeout_s} s")


class Emulated:
    """Devices of a real driver, each built in front of its own emulator, and the emulator of
    each (what the harnesses' ``freeze`` and ``break_`` act on)."""

    def __init__(self) -> None:
        self._emulators: dict[int, Any] = {}

    @contextlib.contextmanager
    def device(self, emulator: contextlib.AbstractContextManager[Any],
               build: Callable[[Any], Any]) -> Iterator[Any]:
        """Enter ``emulator``, yield ``build(emu)`` (an unopened device); close both after."""
        with emulator as emu:
            dev = build(emu)
            self._emulators[id(dev)] = emu
            try:
                yield dev
            finally:
                dev.close()
                del self._emulators[id(dev)]

    def of(self, dev: Any) -> Any:
        """The emulator behind ``dev``."""
        return self._emulators[id(dev)]


def all_harnesses() -> list[Harness]:
    """Every harness of every module in tests/contract/harnesses/."""
    from tests.contract import harnesses as pkg

    out: list[Harness] = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        module = importlib.import_module(f"{pkg.__name__}.{info.name}")
        out.extend(getattr(module, "HARNESSES", []))
    return out
