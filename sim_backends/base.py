"""Common machinery of the simulated devices: sampling on the injected clock, and fault knobs.

A simulated device produces samples at ``rate_hz`` on the clock it was given (simulated or
monotonic). Nothing runs in the background: on every ``read()`` (and every command) the device
catches up, advancing its physics to each due sample time and capturing the sample, so a
simulated minute costs only the computation and a seed makes the run reproducible.

Fault knobs (:class:`FaultConfig`, the ``[devices.NAME.faults]`` table of a rig):
``fail_on_read`` (the Nth read raises DeviceIOError and the device enters ERROR),
``freeze_after_s`` (no new samples after that long: readers see stale data),
``drop_prob`` (each sample lost with that probability), ``latency_s`` (a sample becomes visible
that long after it was taken).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.errors import DeviceIOError, DeviceTimeoutError, LifecycleError
from tpc_hw.interfaces import Device, State
from tpc_hw.kinds import get_kind
from tpc_hw.samples import Stamp, Status

S = TypeVar("S")

MAX_CATCH_UP = 2000
"""At most this many samples are simulated one by one on a read; an older backlog is jumped
over in one physics step (its samples are lost, as from an overflowing device buffer)."""


@dataclass(frozen=True)
class FaultConfig:
    fail_on_read: int = ranged(0, 0, 10**9, "the Nth read fails (0: never)")
    freeze_after_s: float = ranged(
        0.0, 0.0, 1e9, "no samples after this long since open (0: never)"
    )
    drop_prob: float = ranged(0.0, 0.0, 1.0, "probability that a sample is lost")
    latency_s: float = ranged(0.0, 0.0, 10.0, "delay between capture and visibility")


class SimDevice(Device[S], Generic[S]):
    """Base of the simulated backends.

    Subclasses implement ``_advance(t_ns)`` (physics up to ``t_ns``), ``_capture(stamp)`` (a
    sample at the current physics time), and read ``rate_hz`` and ``faults`` from their config.
    """

    _cal_samples: list | None = None
    """While a calibration window records (:meth:`_record_window`), ``_capture`` appends the
    raw reading of each sample here."""
    _rt: RealTimeSync | None = None
    """The device's own sync thread, if it keeps time by itself (:class:`RealTimeSync`)."""
    _period_ns: int | None = None
    """:attr:`period_ns` once computed."""

    def __init__(
        self, config: Any = None, *, clock: Any = None, name: str = "", seed: int = 0
    ) -> None:
        super().__init__(config, clock=clock, name=name, seed=seed)
        self.rng = np.random.default_rng(seed)
        self._fault_rng = np.random.default_rng([seed, 0xFA17])
        self._reads = 0
        self._seq = 0
        self._latest: S | None = None
        self._t_open_ns = 0
        self._next_ns = 0
        self._sim_ns = 0
        self.dropped = 0
        self._faults_override: FaultConfig | None = None
        self._in_flight: deque[S] = deque()

    @property
    def faults(self) -> FaultConfig:
        if self._faults_override is not None:
            return self._faults_override
        return getattr(self.config, "faults", None) or FaultConfig()

    def set_faults(self, faults: FaultConfig) -> None:
        """Replace the fault knobs at run time (tests, the sim teacher, fault drills).

        ``fail_on_read`` counts reads from this call on; ``freeze_after_s`` from open.
        """
        self._faults_override = faults
        self._reads = 0

    def freeze_now(self) -> None:
        """From now on no new samples become visible (the device hangs, readers go stale)."""
        self.sync()
        elapsed = max(1e-9, (self.clock.now_ns() - self._t_open_ns) * 1e-9)
        f = self.faults
        self.set_faults(FaultConfig(f.fail_on_read, elapsed, f.drop_prob, f.latency_s))

    @property
    def period_ns(self) -> int:
        """Sample period (ns) from ``config.rate_hz`` (the config is frozen: computed once)."""
        p = self._period_ns
        if p is None:
            p = self._period_ns = max(1, round(1e9 / float(self.config.rate_hz)))
        return p

    # -- lifecycle ---------------------------------------------------------------------------
    def _on_open(self) -> None:
        now = self.clock.now_ns()
        self._t_open_ns = now
        self._sim_ns = now
        self._next_ns = now
        self._latest = None
        self._in_flight.clear()
        self._reads = 0
        self._on_sim_open(now)

    def _on_sim_open(self, t_ns: int) -> None:
        """Reset the physics at ``t_ns`` (called on open)."""

    def _on_recover(self) -> None:
        # the read counter keeps running: an injected ``fail_on_read`` fault fires once
        pass

    # -- sampling ----------------------------------------------------------------------------
    def _step_physics(self, t_ns: int) -> None:
        if t_ns > self._sim_ns:
            self._advance(t_ns)
            self._sim_ns = t_ns

    def sync(self) -> None:
        """Catch up: simulate and capture every sample due by now.

        A sample is captured at its own time (the physics state then) and becomes visible
        ``latency_s`` later; until then it waits in a queue, as in a transport buffer. A no-op
        off the device's own :class:`RealTimeSync` thread while that thread runs.
        """
        rt = self._rt
        if rt is not None and rt.thread is not None and threading.get_ident() != rt.ident:
            return
        now = self.clock.now_ns()
        if now < self._next_ns and now <= self._sim_ns and not self._in_flight:
            return  # nothing due, nothing in flight, the physics is at now (a command's sync)
        f = self.faults
        latency = round(f.latency_s * 1e9)
        due = now
        if f.freeze_after_s > 0:
            due = min(due, self._t_open_ns + round(f.freeze_after_s * 1e9))
        period = self.period_ns
        backlog = (due - self._next_ns) // period
        if backlog > MAX_CATCH_UP:
            skip = backlog - MAX_CATCH_UP
            self._next_ns += skip * period
            self._seq += skip
            self._step_physics(self._next_ns)
        drop = f.drop_prob
        t_open = self._t_open_ns
        while self._next_ns <= due:
            t = self._next_ns
            if t > self._sim_ns:  # _step_physics(t)
                self._advance(t)
                self._sim_ns = t
            if drop > 0 and self._fault_rng.random() < drop:
                self.dropped += 1
            else:
                sample = self._capture(Stamp(self._seq, t + latency, (t - t_open) * 1e-9))
                if latency:
                    self._in_flight.append(sample)
                else:
                    self._latest = sample
            self._seq += 1
            self._next_ns = t + period
        while self._in_flight and self._in_flight[0].stamp.t_host_ns <= now:  # type: ignore[attr-defined]
            self._latest = self._in_flight.popleft()
        # physics keeps running up to now even when samples are frozen or delayed
        self._step_physics(now)

    def _read(self) -> S:
        self._reads += 1
        n = self.faults.fail_on_read
        if n and self._reads == n:
            raise DeviceIOError(f"{self.name}: injected fault: read #{n} failed")
        self.sync()
        if self._latest is None:
            return self._empty(Stamp(-1, self.clock.now_ns(), None, Status.WAITING_FOR_FIRST_READ))
        return self._latest

    def _record_window(self, method: str, duration_s: float) -> list:
        """The raw readings captured during the next ``duration_s`` of device time (for the
        calibration ``method``), stepping the device clock one period at a time (bounded; a
        SimClock advances at once) so other threads may read meanwhile. ValueError for a
        duration outside (0, 600] s, LifecycleError when not open or in ERROR,
        DeviceTimeoutError when no sample came (a frozen device)."""
        if not (0 < duration_s <= 600):
            raise ValueError(f"calibration duration must be in (0, 600] s, got {duration_s}")
        with self._lock:
            self._require_open(method)
            if self.state is State.ERROR:
                raise LifecycleError(f"{self.name}: {method}() refused: device in ERROR")
            self.sync()
            self._cal_samples = []
        period = self.period_ns
        t_end = self.clock.now_ns() + round(duration_s * 1e9)
        try:
            for _ in range(int(duration_s * 1e9 // period) + 2):  # bounded
                now = self.clock.now_ns()
                if now >= t_end:
                    break
                self.clock.sleep_until(min(t_end, now + period))
                with self._lock:
                    self._require_open(method)
                    self.sync()
        finally:
            with self._lock:
                samples, self._cal_samples = self._cal_samples, None
        if not samples:
            raise DeviceTimeoutError(f"{self.name}: {method} got no sample in {duration_s} s")
        return samples

    # -- to implement ------------------------------------------------------------------------
    def _advance(self, t_ns: int) -> None:
        """Advance the physics from ``self._sim_ns`` to ``t_ns``."""

    def _capture(self, stamp: Stamp) -> S:
        raise NotImplementedError

    def _empty(self, stamp: Stamp) -> S:
        """The sample before the first one: the kind's (:meth:`tpc_hw.kinds.Kind.waiting`), so
        no simulated backend builds its own."""
        return get_kind(self.protocol).waiting(self, stamp)


def rt_stat(attr: str, doc: str) -> Any:
    """A read-only attribute of a :class:`SimDevice` that shows its :class:`RealTimeSync`'s
    ``attr`` (``thread``, ``cpu_ns``, ``steps``)."""
    return property(lambda self: getattr(self._rt, attr), doc=doc)


class RealTimeSync:
    """A thread that runs a :class:`SimDevice`'s ``sync()`` every device period on the
    monotonic clock, for a device that keeps its own time like the hardware (the arm board's
    physics, the pads' reports) instead of catching up when read. While it runs, ``sync()``
    from any other thread is a no-op (:meth:`SimDevice.sync`). ``cpu_ns``/``steps``: the
    thread's CPU time (ns) and sync count."""

    def __init__(self, device: SimDevice, label: str, default_name: str) -> None:
        self.device, self.label, self.default_name = device, label, default_name
        self.thread: threading.Thread | None = None
        self.ident = 0
        self.stop_event = threading.Event()
        self.cpu_ns = 0
        self.steps = 0
        device._rt = self

    def start(self, enabled: bool) -> None:
        """Start the thread if ``enabled`` and the clock is real (a SimClock never needs it);
        the first sample exists before this returns."""
        dev = self.device
        if not enabled or getattr(dev.clock, "simulated", False):
            return
        self.stop_event.clear()
        dev.sync()
        self.thread = threading.Thread(target=self._main, daemon=True,
                                       name=f"{dev.name or self.default_name}-{self.label}")
        self.thread.start()

    def stop(self) -> None:
        th, self.thread = self.thread, None
        if th is not None:
            self.stop_event.set()
            if th is not threading.current_thread():
                th.join(timeout=1.0)

    def _main(self) -> None:
        dev = self.device
        self.ident = threading.get_ident()
        period = dev.period_ns
        nxt = time.monotonic_ns()
        tt = time.thread_time_ns
        while not self.stop_event.is_set():
            nxt += period
            delay = nxt - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay * 1e-9)
            else:
                nxt = time.monotonic_ns()  # late: no burst of catch-up steps (sync catches up)
            c0 = tt()
            if not dev._lock.acquire(timeout=0.01):  # close() holds the lock while it stops us
                continue
            try:
                if self.stop_event.is_set() or dev.state is State.CLOSED:
                    break
                dev.sync()
            finally:
                dev._lock.release()
            self.cpu_ns += tt() - c0
            self.steps += 1
