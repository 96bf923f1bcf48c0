"""SimDevice sampling and fault knobs, on a device whose physics is the clock itself."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.errors import DeviceIOError, StaleDataError
from tpc_hw.interfaces import State
from tpc_hw.samples import JointState, Stamp
from tpc_hw.sim_backends.base import FaultConfig, SimDevice


@dataclass(frozen=True)
class _Cfg:
    rate_hz: float = 100.0
    faults: FaultConfig = FaultConfig()


class _Clockwork(SimDevice[JointState]):
    """q[0] is the physics time (s since open) at which the sample was captured."""

    protocol = "arm"
    config_class = _Cfg

    def _on_sim_open(self, t_ns: int) -> None:
        self.t_phys = 0.0

    def _advance(self, t_ns: int) -> None:
        self.t_phys = (t_ns - self._t_open_ns) * 1e-9

    def _capture(self, stamp: Stamp) -> JointState:
        return JointState(stamp, np.full(7, self.t_phys), np.zeros(7))

    def _empty(self, stamp: Stamp) -> JointState:
        return JointState(stamp, np.full(7, np.nan), np.full(7, np.nan))


def _dev(**faults: float) -> tuple[_Clockwork, SimClock]:
    clock = SimClock()
    dev = _Clockwork(_Cfg(faults=FaultConfig(**faults)), clock=clock)
    dev.open()
    return dev, clock


def test_samples_carry_the_state_at_their_own_time() -> None:
    dev, clock = _dev()
    clock.advance_s(1.234)
    s = dev.read()
    assert s.q[0] == pytest.approx(1.23)  # the newest 10 ms sample, not the state at 1.234
    assert s.stamp.seq == 123


def test_latency_delays_visibility_but_not_capture_time() -> None:
    dev, clock = _dev(latency_s=0.3)
    clock.advance_s(0.25)
    assert dev.read().stamp.status.name == "WAITING_FOR_FIRST_READ"
    clock.advance_s(0.75)  # now = 1.0 s
    s = dev.read()
    assert s.q[0] == pytest.approx(0.70)  # captured at 0.70 s, visible at 1.00 s
    assert s.stamp.t_host_ns == clock.now_ns()
    assert dev.read_latest(0.01).q[0] == pytest.approx(0.70)  # age counts from arrival


def test_freeze_stops_new_samples_and_reads_go_stale() -> None:
    dev, clock = _dev(freeze_after_s=0.5)
    clock.advance_s(2.0)
    s = dev.read()
    assert s.q[0] == pytest.approx(0.5)
    with pytest.raises(StaleDataError):
        dev.read_latest(1.0)
    assert dev.state is State.INACTIVE


def test_drops_lose_samples_at_the_configured_rate() -> None:
    dev, clock = _dev(drop_prob=0.25)
    for _ in range(400):
        clock.advance_s(0.01)
        dev.read()
    assert 60 <= dev.dropped <= 140


def test_fail_on_nth_read_enters_error_once() -> None:
    dev, clock = _dev(fail_on_read=3)
    dev.read()
    dev.read()
    with pytest.raises(DeviceIOError, match="read #3"):
        dev.read()
    assert dev.state is State.ERROR
    dev.recover()
    clock.advance_s(0.1)
    assert dev.read().q[0] == pytest.approx(0.1)
