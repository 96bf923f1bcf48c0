"""The cycle scheduler shared by the loops: absolute deadlines, overruns, freezes, GC."""

from __future__ import annotations

import gc

import pytest

from tpc_hw.clock import SimClock
from tpc_hw.control.scheduler import CycleScheduler


def run(sched: CycleScheduler, clock: SimClock, work_ns: dict[int, int], n: int) -> list[int]:
    starts = []
    with sched.running():
        for i in range(n):
            starts.append(sched.wait() - sched.t0_ns)
            clock.advance(work_ns.get(i, 0))
            sched.mark()
            sched.end_cycle()
    return starts


def test_an_overrun_skips_the_missed_ticks_and_keeps_the_schedule_absolute():
    clock = SimClock()
    sched = CycleScheduler(clock, 100.0, ("work",), 10)
    starts = run(sched, clock, {2: 25_000_000}, 6)  # cycle 2 takes 2.5 periods
    assert starts == [0, 10_000_000, 20_000_000, 50_000_000, 60_000_000, 70_000_000]
    assert sched.missed == 1 and sched.freezes == 0  # 25 ms < the 30 ms freeze threshold
    st = sched.stats()
    assert st.cycles == 6 and st.missed_deadlines == 1 and st.stages == ("work",)


def test_a_cycle_far_past_its_deadline_marks_the_next_one_frozen():
    clock = SimClock()
    sched = CycleScheduler(clock, 100.0, ("work",), 10)
    frozen = []
    with sched.running():
        for i in range(4):
            sched.wait()
            frozen.append(sched.frozen)
            clock.advance(2_000_000_000 if i == 1 else 0)
            sched.end_cycle()
    assert frozen == [False, False, True, False]
    assert sched.freezes == 1 and sched.late_ns >= 2_000_000_000


def test_overdue_inside_a_cycle_is_seen_before_the_command():
    clock = SimClock()
    sched = CycleScheduler(clock, 1000.0, ("work",), 10, freeze_s=0.005)
    with sched.running():
        sched.wait()
        assert not sched.overdue()
        clock.advance(6_000_000)
        assert sched.overdue()
        sched.end_cycle()
        sched.wait()
        assert sched.frozen


def test_the_gc_is_off_while_running_and_restored_after():
    sched = CycleScheduler(SimClock(), 100.0, (), 1)
    assert gc.isenabled()
    with sched.running():
        assert not gc.isenabled()
    assert gc.isenabled()


def test_bad_rates_are_refused():
    with pytest.raises(ValueError):
        CycleScheduler(SimClock(), 0.0, (), 1)
    with pytest.raises(ValueError):
        CycleScheduler(SimClock(), 100.0, (), 0)


def test_realtime_scheduling_is_given_back_after_the_run():
    import os

    before = (os.sched_getscheduler(0), os.sched_getaffinity(0))
    sched = CycleScheduler(SimClock(), 100.0, (), 1)
    with sched.running(realtime_priority=1):
        assert sched.realtime is not None
        granted = sched.realtime.fifo == "granted"
        assert granted == (os.sched_getscheduler(0) == os.SCHED_FIFO)
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == before


def test_a_swallowed_signal_ends_the_cycle_loop_at_its_next_deadline():
    """CPython drops an exception raised in a C callback (a numba compile, say); the latch keeps
    it pending and the scheduler raises it at the next cycle, so the loop stops the arm."""
    import signal

    from tpc_hw.cli import signals

    clock = SimClock()
    sched = CycleScheduler(clock, 100.0, ("work",), 10)
    latch = signals.install()
    try:
        with sched.running():
            sched.wait()
            sched.mark()
            sched.end_cycle()
            latch.signum, latch.pending = signal.SIGTERM, True  # as the unraisable hook does
            with pytest.raises(signals.Interrupted):
                sched.wait()
        assert not latch.pending
    finally:
        signals.uninstall()
