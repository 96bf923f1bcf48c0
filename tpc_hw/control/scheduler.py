"""The cycle skeleton shared by the control loops: schedule, timing, hold and resume.

:class:`CycleScheduler` runs a loop body at absolute deadlines ``t0 + k T`` on the injected
clock and keeps its timing; :class:`ArmChannel` is the per-arm command state of a loop (hold,
resume from the measured state, the previous safe command). :class:`~tpc_hw.control.loop.TpcLoop`
and :class:`~tpc_hw.control.teleop.TeleopLoop` use both and contain only their own algorithm.

Schedule. :meth:`CycleScheduler.wait` sleeps until the next deadline and returns the clock time;
:meth:`CycleScheduler.end_cycle` records the cycle and picks the next deadline. A cycle whose
compute ends after the next deadline is an overrun (``missed``); the ticks already missed are
skipped, so the schedule stays absolute (no drift, no burst of catch-up cycles).

Freeze. The loop measures itself: a cycle that starts, or ends, more than ``freeze_ns`` after its
deadline (the process was SIGSTOPped, descheduled for a long time, or the clock jumped) counts
as a freeze (``freezes``) and :attr:`CycleScheduler.frozen` is set for that cycle. What the arm
did meanwhile is unknown (its watchdog may have stopped it), so every :class:`ArmChannel`
restarts from the measured state, exactly as after a hold (002's safe resume, issue 12 Build 3):
nothing computed before the freeze is sent after it.

Timing per cycle: wake-up lateness (jitter) on the loop clock; compute time, stage times (wall,
``perf_counter_ns``) and CPU time of the loop thread (``thread_time_ns``: the code's own cost,
without preemption), also with the simulated clock. A stage is closed by :meth:`mark` or, in a
loop body that wants it cheaper (~0.15 us instead of ~0.7 us on the loop's machine), by writing
the clock into :attr:`CycleScheduler.stamps` itself; the stage times are the differences,
taken once in :meth:`CycleScheduler.stats`.

GC: :meth:`CycleScheduler.running` disables the cyclic garbage collector for the run (a
collection costs milliseconds); the loops allocate no reference cycles, so memory stays bounded.
:func:`apply_realtime` asks for SCHED_FIFO, CPU affinity and locked memory (the practices of
ros2_control's realtime_tools) and says which were granted; it never fails the run.

Hand-written: the Python standard library gives the clock and ``sched_setscheduler``, but no
library runs a fixed-rate cycle with overrun accounting; ``sched`` and asyncio have relative,
drifting timers and no per-stage statistics.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from tpc_hw.cli import signals
from tpc_hw.clock import Clock
from tpc_hw.control.safety import SafetySupervisor
from tpc_hw.control.smoothing import JointSmoother
from tpc_hw.errors import DeviceError


@dataclass
class LoopStats:
    """Timing of one run: ns arrays per executed cycle, stage names ``stages``."""

    rate_hz: float
    cycles: int
    missed_deadlines: int
    compute_ns: np.ndarray
    jitter_ns: np.ndarray
    stage_ns: np.ndarray
    wall_s: float
    stages: tuple[str, ...] = ()
    cpu_ns: np.ndarray | None = None
    """CPU time of this thread per cycle (``thread_time_ns``): the compute without preemption."""
    freezes: int = 0
    """Cycles that started or ended more than the freeze threshold after their deadline."""
    stage_cpu_ns: np.ndarray | None = None
    """CPU time of this thread per cycle and stage (``stage_cpu=True`` only), like stage_ns."""

    def summary(self) -> dict[str, Any]:
        """p50/p99/max of compute and jitter (us), miss ratio, mean and p99 stage time (us)."""

        def pct(a: np.ndarray | None, p: float) -> float:
            return float(np.percentile(a, p)) * 1e-3 if a is not None and a.size else float("nan")

        out: dict[str, Any] = {
            "cycles": self.cycles,
            "missed_deadlines": self.missed_deadlines,
            "missed_ratio": self.missed_deadlines / max(self.cycles, 1),
            "freezes": self.freezes,
            "compute_p50_us": pct(self.compute_ns, 50),
            "compute_p99_us": pct(self.compute_ns, 99),
            "compute_max_us": pct(self.compute_ns, 100),
            "jitter_p99_us": pct(self.jitter_ns, 99),
            "cpu_p50_us": pct(self.cpu_ns, 50),
            "cpu_p99_us": pct(self.cpu_ns, 99),
            "wall_s": self.wall_s,
        }
        if self.stage_ns.size:
            for i, s in enumerate(self.stages):
                out[f"stage_{s}_mean_us"] = float(self.stage_ns[:, i].mean()) * 1e-3
                out[f"stage_{s}_p99_us"] = float(np.percentile(self.stage_ns[:, i], 99)) * 1e-3
        if self.stage_cpu_ns is not None and self.stage_cpu_ns.size:
            for i, s in enumerate(self.stages):
                col = self.stage_cpu_ns[:, i]
                out[f"stage_{s}_cpu_mean_us"] = float(col.mean()) * 1e-3
                out[f"stage_{s}_cpu_p99_us"] = float(np.percentile(col, 99)) * 1e-3
        return out


class CycleScheduler:
    """Absolute-deadline cycles at ``rate_hz`` on ``clock``, at most ``max_cycles`` of them.

    ``stages``: names of the timed stages of one cycle (:meth:`mark` closes the next one).
    ``freeze_s``: a cycle starting or ending this much after its deadline is a freeze (default:
    the larger of 3 periods and 20 ms). ``stage_cpu``: also record each stage's CPU time
    (``thread_time_ns``, ~1 us per stage and cycle: a profiling option, off by default).
    Not thread-safe: one loop thread owns it.
    """

    def __init__(
        self,
        clock: Clock,
        rate_hz: float,
        stages: tuple[str, ...],
        max_cycles: int,
        *,
        freeze_s: float | None = None,
        stage_cpu: bool = False,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        if max_cycles < 1:
            raise ValueError(f"max_cycles must be >= 1, got {max_cycles}")
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.period_ns = round(1e9 / rate_hz)
        self.dt_s = 1.0 / rate_hz
        self.stages = stages
        self.max_cycles = int(max_cycles)
        f = max(3.0 / rate_hz, 0.02) if freeze_s is None else float(freeze_s)
        self.freeze_ns = round(f * 1e9)
        self.compute_ns = np.zeros(max_cycles, dtype=np.int64)
        self.cpu_ns = np.zeros(max_cycles, dtype=np.int64)
        self.jitter_ns = np.zeros(max_cycles, dtype=np.int64)
        self.stage_cpu = bool(stage_cpu)
        n_st = len(stages)
        self.stamps: list[int] = [0] * (n_st + 1)
        """This cycle's stage ends (``perf_counter_ns``): ``stamps[0]`` the cycle's start (set
        by :meth:`wait`), ``stamps[i]`` the end of stage ``i - 1`` (0: not run this cycle).
        A loop body may write it directly (``stamps[i] = time.perf_counter_ns()``) instead of
        calling :meth:`mark`; :meth:`end_cycle` keeps the row and clears it."""
        self.cpu_stamps: list[int] = [0] * (n_st + 1)
        """The same for the thread's CPU time (``thread_time_ns``; read with ``stage_cpu``)."""
        self._zeros = [0] * n_st
        self._stamp_log = np.zeros((max_cycles, n_st + 1), dtype=np.int64)
        self._cpu_log = np.zeros((max_cycles if stage_cpu else 0, n_st + 1), np.int64)
        self.cycles = self.missed = self.freezes = 0  # executed, overran, frozen cycles
        self.frozen = False
        """True for a cycle that follows a freeze (its devices must restart from measured)."""
        self.realtime: RealtimeReport | None = None
        """What :meth:`running` was granted when it asked for real-time scheduling."""
        self.late_ns = 0
        """Lateness of the freeze that set :attr:`frozen` (ns)."""
        self.t0_ns = self._wall0 = 0  # first deadline (clock), its perf_counter
        self._k = self._stage = 0  # next deadline index, next stage of this cycle
        self._ended_late = False
        self._start = self._c = 0  # cycle start (wall), cycle CPU start
        self._pc = time.perf_counter_ns
        self._tt = time.thread_time_ns

    @property
    def exhausted(self) -> bool:
        return self.cycles >= self.max_cycles

    @property
    def next_index(self) -> int:
        """Index ``k`` of the next deadline ``t0 + k T`` (missed ticks skipped)."""
        return self._k

    def start(self) -> None:
        """Take ``t0`` (the first deadline) now."""
        self._wall0 = self._pc()
        self.t0_ns = self.clock.now_ns()
        self._k = 0

    def wait(self) -> int:
        """Sleep until the next deadline; the clock time (ns) at the start of the cycle."""
        tick = self.t0_ns + self._k * self.period_ns
        self.clock.sleep_until(tick)
        signals.check()  # a SIGINT/SIGTERM CPython swallowed in a C callback ends the run here
        now = self.clock.now_ns()
        late = now - tick
        self.jitter_ns[self.cycles] = late
        self.frozen = False
        if late > self.freeze_ns:
            self.late_ns = late
        if late > self.freeze_ns or self._ended_late:
            self.frozen = True
            self.freezes += 1
        self._ended_late = False
        self._stage = 0
        self.stamps[0] = self._start = self._pc()
        self.cpu_stamps[0] = self._c = self._tt()
        return now

    def mark(self) -> None:
        """Close the next stage of this cycle (stages in the order of ``stages``)."""
        self._stage += 1
        self.stamps[self._stage] = self._pc()
        if self.stage_cpu:
            self.cpu_stamps[self._stage] = self._tt()

    def skip(self, n: int = 1) -> None:
        """Leave ``n`` stages at 0 (not run this cycle)."""
        self._stage += n

    def overdue(self) -> bool:
        """True if this cycle is already more than the freeze threshold past its deadline.

        Checked just before a command: a cycle frozen inside (its state was read before the
        freeze) must not send what it computed; the next cycle then counts as frozen.
        """
        late = self.clock.now_ns() - (self.t0_ns + self._k * self.period_ns)
        if late > self.freeze_ns:
            self._ended_late = True
            self.late_ns = late
            return True
        return False

    def end_cycle(self) -> None:
        """Record this cycle's compute and CPU time; schedule the next deadline."""
        c = self.cycles
        self.compute_ns[c] = self._pc() - self._start
        self.cpu_ns[c] = self._tt() - self._c
        self._stamp_log[c] = self.stamps
        self.stamps[1:] = self._zeros
        if self.stage_cpu:
            self._cpu_log[c] = self.cpu_stamps
            self.cpu_stamps[1:] = self._zeros
        self.cycles = c + 1
        self._k += 1
        now = self.clock.now_ns()
        nxt = self.t0_ns + self._k * self.period_ns
        if now > nxt:
            self.missed += 1
            # a cycle that ran past its deadline by more than the freeze threshold was frozen
            # inside (e.g. SIGSTOP between read and command): the next cycle restarts
            if now - (nxt - self.period_ns) > self.freeze_ns:
                self._ended_late = True
                self.late_ns = now - (nxt - self.period_ns)
            self._k = -(-(now - self.t0_ns) // self.period_ns)

    @contextlib.contextmanager
    def running(self, realtime_priority: int = 0) -> Iterator[CycleScheduler]:
        """``start()`` and the cyclic GC off for the body; the GC state is restored after.

        ``realtime_priority`` > 0: the loop thread asks for SCHED_FIFO at that priority, the
        last CPU of its affinity set and locked memory for the body (:func:`apply_realtime`;
        what was granted is in :attr:`realtime`), and gets its old scheduling back after.
        """
        was = gc.isenabled()
        aff: set[int] | None = None
        if realtime_priority > 0:
            with contextlib.suppress(OSError, AttributeError):
                aff = os.sched_getaffinity(0)
            cpus = {max(aff)} if aff else None
            self.realtime = apply_realtime(priority=realtime_priority, cpus=cpus)
        gc.disable()
        try:
            self.start()
            yield self
        finally:
            if was:
                gc.enable()
            if realtime_priority > 0:
                restore_scheduling()
                if aff:
                    with contextlib.suppress(OSError):
                        os.sched_setaffinity(0, aff)

    @property
    def stage_ns(self) -> np.ndarray:
        """(cycles, stages) wall time of each stage of the executed cycles (ns; 0: not run)."""
        return _stage_times(self._stamp_log[:self.cycles])

    @property
    def stage_cpu_ns(self) -> np.ndarray:
        """The same for CPU time (``stage_cpu`` only; else no rows)."""
        return _stage_times(self._cpu_log[:self.cycles])

    def stats(self) -> LoopStats:
        c = self.cycles
        return LoopStats(
            self.rate_hz,
            c,
            self.missed,
            self.compute_ns[:c].copy(),
            self.jitter_ns[:c].copy(),
            self.stage_ns,
            (self._pc() - self._wall0) * 1e-9,
            self.stages,
            cpu_ns=self.cpu_ns[:c].copy(),
            freezes=self.freezes,
            stage_cpu_ns=self.stage_cpu_ns if self.stage_cpu else None,
        )


def _stage_times(log: np.ndarray) -> np.ndarray:
    """Stage times from rows of stamps (column 0 the cycle's start, 0: a stage not run): each
    run stage from the previous stamp that was taken, as :meth:`CycleScheduler.mark` closes it
    (a skipped stage is 0 and its time goes to the next stage run)."""
    if not log.shape[0]:
        return np.zeros((0, max(log.shape[1] - 1, 0)), dtype=np.int64)
    last = np.maximum.accumulate(log, axis=1)  # stamps increase within a cycle
    out = np.diff(last, axis=1)
    out[log[:, 1:] == 0] = 0
    return out


class ArmChannel:
    """Per-arm command state of a loop: smoother, safety, previous command, resume gate.

    The gate: after :meth:`hold` (a stale or failed device, a pause) or a freeze of the loop,
    :meth:`resume` restarts the smoother from the *measured* joint state and takes the measured
    velocity as the previous command, so the first command after it ramps from what the arm
    really does (zero after a watchdog stop) within the acceleration and jerk limits.
    """

    def __init__(self, arm: Any, smoother: JointSmoother, safety: SafetySupervisor) -> None:
        self.arm = arm
        self.name = str(getattr(arm, "name", "") or "arm")
        self.smoother = smoother
        self.safety = safety
        n = smoother.n
        self.dq_prev = np.zeros(n)
        self.ddq_prev = np.zeros(n)
        self.need_reset = True
        self.resumes = 0
        """How many times motion restarted from the measured state (the first start included)."""

    def hold(self, reason: str, now_ns: int, *, restart: bool = False) -> None:
        """Stop the arm for ``reason``; motion restarts only through :meth:`resume`.
        ``restart``: the hold's clock starts again now (a hold of another kind)."""
        self.safety.hold(reason, now_ns, restart=restart)
        self.dq_prev[:] = 0.0
        self.ddq_prev[:] = 0.0
        self.need_reset = True

    def invalidate(self) -> None:
        """The loop was frozen: what the arm did meanwhile is unknown; restart from measured."""
        self.need_reset = True

    def resume(self, q: np.ndarray, dq: np.ndarray, now_ns: int) -> bool:
        """If a restart is due, release the hold and restart from the measured ``q``, ``dq``."""
        if not self.need_reset:
            return False
        self.safety.release(now_ns)
        self.smoother.reset(q, dq)
        self.dq_prev[:] = self.smoother.dq
        self.ddq_prev[:] = 0.0
        self.need_reset = False
        self.resumes += 1
        return True

    def send(self, dq: np.ndarray, ddq: np.ndarray, now_ns: int) -> bool:
        """Send the safe velocity ``dq`` rad/s; a device error holds the arm (False)."""
        try:
            self.arm.send_velocity(dq)
        except DeviceError as exc:
            self.hold(f"{self.name}: {exc}", now_ns)
            return False
        self.dq_prev[:] = dq
        self.ddq_prev[:] = ddq
        return True

    def stop(self) -> None:
        with contextlib.suppress(DeviceError):
            self.arm.stop()


@dataclass(frozen=True)
class RealtimeReport:
    """What :func:`apply_realtime` asked for and got (``granted`` per setting, with the reason)."""

    fifo: str
    affinity: str
    mlock: str

    def __str__(self) -> str:
        return f"SCHED_FIFO: {self.fifo}; affinity: {self.affinity}; mlockall: {self.mlock}"


def apply_realtime(
    *, priority: int = 80, cpus: set[int] | None = None, lock_memory: bool = True
) -> RealtimeReport:
    """SCHED_FIFO ``priority`` for the calling thread, pin it to ``cpus``, lock memory.

    Each setting is tried independently; a refusal (no CAP_SYS_NICE, a container, no such CPU)
    is reported, never raised. Linux only; elsewhere every setting reports "unsupported".
    """

    def attempt(fn: Any) -> str:
        try:
            fn()
        except (OSError, AttributeError, ValueError) as exc:
            return f"refused ({exc.__class__.__name__}: {exc})"
        return "granted"

    fifo = attempt(lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority)))
    aff = "not asked"
    if cpus:
        aff = attempt(lambda: os.sched_setaffinity(0, cpus))
        if aff == "granted":
            aff = f"granted (CPUs {sorted(cpus)})"
    ml = "not asked"
    if lock_memory:

        def lock() -> None:
            name = ctypes.util.find_library("c")
            if name is None:
                raise OSError("no libc")
            libc = ctypes.CDLL(name, use_errno=True)
            if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE
                err = ctypes.get_errno()
                raise OSError(err, os.strerror(err))

        ml = attempt(lock)
    return RealtimeReport(fifo, aff, ml)


def restore_scheduling() -> None:
    """Undo :func:`apply_realtime`: SCHED_OTHER for the calling thread, memory unlocked."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError, AttributeError):
        name = ctypes.util.find_library("c")
        if name is not None:
            ctypes.CDLL(name).munlockall()
