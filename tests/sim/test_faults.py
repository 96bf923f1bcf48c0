"""Fault knobs of every sim sensor, set in the config (a rig's ``[devices.X.faults]``)."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.errors import DeviceIOError, StaleDataError
from tpc_hw.interfaces import State
from tpc_hw.registry import backend_names, get_backend
from tpc_hw.sim_backends.base import FaultConfig

IDS = sorted(n for n in backend_names() if n.startswith("sim.") and n != "sim.arm")
"""Every registered sim sensor (the arm's fault knobs are in tests/robot/test_sim_arm.py)."""
DEVICES = [(get_backend(n), get_backend(n).config_class) for n in IDS]


def _open(kind: tuple[type, type], faults: FaultConfig) -> tuple[object, SimClock]:
    cls, cfg = kind
    clock = SimClock()
    dev = cls(cfg(rate_hz=20.0, faults=faults), clock=clock, seed=1)
    dev.open()
    return dev, clock


@pytest.mark.parametrize("kind", DEVICES, ids=IDS)
def test_fail_on_the_nth_read_then_recover(kind: tuple[type, type]) -> None:
    dev, clock = _open(kind, FaultConfig(fail_on_read=3))
    dev.read()
    dev.read()
    with pytest.raises(DeviceIOError, match="read #3"):
        dev.read()
    assert dev.state is State.ERROR
    with pytest.raises(DeviceIOError):
        dev.read()
    dev.recover()
    for _ in range(5):  # the injected fault fires once
        clock.advance_s(0.05)
        assert dev.read().stamp.ok


@pytest.mark.parametrize("kind", DEVICES, ids=IDS)
def test_freeze_makes_readers_stale(kind: tuple[type, type]) -> None:
    dev, clock = _open(kind, FaultConfig(freeze_after_s=0.5))
    clock.advance_s(0.4)
    dev.read_latest(0.1)
    clock.advance_s(1.0)
    f = dev.read()
    assert f.stamp.t_device_s <= 0.5 + 1e-9
    with pytest.raises(StaleDataError):
        dev.read_latest(0.2)
    assert dev.state is State.INACTIVE


@pytest.mark.parametrize("kind", DEVICES, ids=IDS)
def test_dropped_samples_leave_gaps_in_seq(kind: tuple[type, type]) -> None:
    dev, clock = _open(kind, FaultConfig(drop_prob=0.4))
    seqs = []
    for _ in range(100):
        clock.advance_s(0.05)  # one sample per read
        seqs.append(dev.read().stamp.seq)
    steps = np.diff(seqs)
    assert dev.dropped > 20
    assert (steps == 0).any() and (steps == 1).any()  # some reads saw nothing new


@pytest.mark.parametrize("kind", DEVICES, ids=IDS)
def test_latency_delays_every_sample(kind: tuple[type, type]) -> None:
    dev, clock = _open(kind, FaultConfig(latency_s=0.2))
    t_open = clock.now_ns()
    for _ in range(20):
        clock.advance_s(0.05)
        f = dev.read()
        if f.stamp.ok:
            age = (clock.now_ns() - t_open) * 1e-9 - f.stamp.t_device_s
            assert age >= 0.2 - 1e-9
    assert f.stamp.ok
