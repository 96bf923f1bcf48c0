"""The emulators' device clock: call a tick at a fixed rate until stopped (absolute schedule),
and their "stop sending" knob (:class:`Freezable`)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


def run_periodic(stop: threading.Event, period_s: float, tick: Callable[[], None]) -> None:
    """Call ``tick()`` every ``period_s`` until ``stop`` is set; a late tick restarts the
    schedule from now instead of bursting to catch up (as a device's own timer does)."""
    next_t = time.monotonic()
    while not stop.is_set():
        next_t += period_s
        delay = next_t - time.monotonic()
        if delay > 0:
            stop.wait(delay)
        else:
            next_t = time.monotonic()
        tick()


class Freezable:
    """The test knob of every emulator: while :attr:`frozen` its clock ticks but it sends
    nothing (a hung device)."""

    frozen: bool = False

    def freeze(self) -> None:
        self.frozen = True

    def unfreeze(self) -> None:
        self.frozen = False
