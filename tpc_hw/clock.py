"""Clocks: the monotonic host clock and a simulated clock.

Every device and the control loop take a clock by injection. Times are integer nanoseconds.
With :class:`SimClock`, ``sleep_until`` advances simulated time instantly, so a simulated minute
runs as fast as the computation allows and a run is reproducible.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    def now_ns(self) -> int: ...

    def sleep_until(self, t_ns: int) -> None: ...

    @property
    def simulated(self) -> bool: ...


def now_s(clock: Clock) -> float:
    return clock.now_ns() * 1e-9


class MonotonicClock:
    """``time.monotonic_ns`` with a hybrid sleep: a coarse ``time.sleep``, then a spin.

    The last ``spin_ns`` before a deadline are spent spinning (default 1 ms). Waking from a
    sleep costs far more than the wake-up jitter: on this class of machine the same control
    cycle runs about 3x slower right after a sleep (cold caches, a descheduled vCPU, see
    ``bench/loop.py``). So a 1 kHz loop spins all the time (one core, as real-time loops
    usually get) and a 100 Hz loop sleeps 9 ms of its 10 ms period. The spin releases the GIL
    at every turn (``time.sleep(0)``), so a device thread in the same process (the sim arm's
    physics) runs in the loop's slack rather than preempting its cycle.
    """

    simulated = False

    def __init__(self, spin_ns: int = 1_000_000) -> None:
        self._spin_ns = spin_ns

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, t_ns: int) -> None:
        remaining = t_ns - time.monotonic_ns()
        if remaining > self._spin_ns:
            time.sleep((remaining - self._spin_ns) * 1e-9)
        while time.monotonic_ns() < t_ns:
            time.sleep(0)  # spin, but let other Python threads (a device's own) take the GIL


class SimClock:
    """Simulated time, starting at ``start_ns``; advanced by ``advance`` or ``sleep_until``.

    Thread-safe; time never goes backwards.
    """

    simulated = True

    def __init__(self, start_ns: int = 1_000_000_000) -> None:
        self._t = int(start_ns)
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        return self._t

    def advance(self, dt_ns: int) -> None:
        if dt_ns < 0:
            raise ValueError("SimClock cannot go backwards")
        with self._lock:
            self._t += int(dt_ns)

    def advance_s(self, dt_s: float) -> None:
        self.advance(round(dt_s * 1e9))

    def sleep_until(self, t_ns: int) -> None:
        with self._lock:
            if t_ns > self._t:
                self._t = int(t_ns)


def make_clock(kind: str) -> Clock:
    if kind == "sim":
        return SimClock()
    if kind == "monotonic":
        return MonotonicClock()
    raise ValueError(f"unknown clock kind {kind!r}: expected 'sim' or 'monotonic'")
