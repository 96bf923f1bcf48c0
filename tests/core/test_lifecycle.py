"""The Device base: lifecycle state machine, read/read_latest, errors."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.errors import DeviceIOError, LifecycleError, NotConnectedError, StaleDataError
from tpc_hw.interfaces import Device, State
from tpc_hw.samples import JointState, Stamp, Status


class _Dev(Device[JointState]):
    protocol = "arm"

    def __init__(self, clock: SimClock) -> None:
        super().__init__(clock=clock, name="dev")
        self.calls: list[str] = []
        self.sample: JointState | None = None
        self.fail_next = False

    def _on_open(self) -> None:
        self.calls.append("open")

    def _on_activate(self) -> None:
        self.calls.append("activate")

    def _on_deactivate(self) -> None:
        self.calls.append("deactivate")

    def _on_close(self) -> None:
        self.calls.append("close")

    def _read(self) -> JointState:
        if self.fail_next:
            raise DeviceIOError("cable pulled")
        assert self.sample is not None
        return self.sample

    def command(self) -> None:
        self._require_active("command")


def _state(clock: SimClock, status: Status = Status.OK) -> JointState:
    return JointState(Stamp(0, clock.now_ns(), None, status), np.zeros(7), np.zeros(7))


def test_state_machine_calls_each_hook_once() -> None:
    clock = SimClock()
    dev = _Dev(clock)
    assert dev.state is State.CLOSED
    dev.open()
    dev.open()
    dev.activate()
    dev.activate()
    dev.close()
    dev.close()
    assert dev.calls == ["open", "activate", "deactivate", "close"]


def test_commands_need_active() -> None:
    dev = _Dev(SimClock())
    with pytest.raises(NotConnectedError):
        dev.command()
    dev.open()
    with pytest.raises(LifecycleError, match="inactive"):
        dev.command()
    dev.activate()
    dev.command()


def test_fault_enters_error_deactivates_and_recover_returns_inactive() -> None:
    clock = SimClock()
    dev = _Dev(clock)
    dev.sample = _state(clock)
    dev.open()
    dev.activate()
    dev.fail_next = True
    with pytest.raises(DeviceIOError, match="cable pulled"):
        dev.read()
    assert dev.state is State.ERROR
    assert "deactivate" in dev.calls
    with pytest.raises(LifecycleError):
        dev.command()
    with pytest.raises(LifecycleError, match="recover"):
        dev.activate()
    dev.fail_next = False
    dev.recover()
    assert dev.state is State.INACTIVE
    assert dev.read() is dev.sample


def test_read_latest_rejects_old_and_not_ok_samples() -> None:
    clock = SimClock()
    dev = _Dev(clock)
    dev.open()
    dev.sample = _state(clock, Status.WAITING_FOR_FIRST_READ)
    with pytest.raises(StaleDataError, match="WAITING_FOR_FIRST_READ"):
        dev.read_latest(1.0)
    dev.sample = _state(clock)
    assert dev.read_latest(0.1) is dev.sample
    clock.advance_s(0.2)
    with pytest.raises(StaleDataError, match="old"):
        dev.read_latest(0.1)


def test_sim_clock_never_goes_back_and_sleep_advances() -> None:
    clock = SimClock(start_ns=0)
    clock.sleep_until(5_000)
    assert clock.now_ns() == 5_000
    clock.sleep_until(1_000)
    assert clock.now_ns() == 5_000
    with pytest.raises(ValueError):
        clock.advance(-1)
