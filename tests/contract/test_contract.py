"""The contract every backend of a protocol honours, run over every registered backend.

Sim backends, real drivers (against their wire-level emulators) and remote proxies (against a
daemon) all pass the same assertions; a backend joins by adding a harness file.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.contract.harness import Harness, all_harnesses
from tpc_hw.errors import (
    DeviceError,
    LifecycleError,
    LimitViolationError,
    NotConnectedError,
    StaleDataError,
)
from tpc_hw.interfaces import PROTOCOLS, State
from tpc_hw.kinds import STR, all_kinds
from tpc_hw.registry import backend_names
from tpc_hw.samples import Status

HARNESSES = all_harnesses()
ALL_ARMS = [h for h in HARNESSES if h.protocol == "arm"]
"""Every arm backend, a replayed arm included (it refuses bad commands like the others)."""
ARM = [h for h in ALL_ARMS if h.extra.get("commandable", True)]
"""The arms that move when commanded."""


def _ids(hs: list[Harness]) -> list[str]:
    """The backend name, with the kind for a backend serving several (``remote-ft``)."""
    shared = {h.name for h in HARNESSES if sum(g.name == h.name for g in HARNESSES) > 1}
    return [f"{h.name}-{h.protocol}" if h.name in shared else h.name for h in hs]


def test_every_registered_backend_has_a_harness() -> None:
    missing = sorted(set(backend_names()) - {h.name for h in HARNESSES})
    assert not missing, f"backends without a contract harness: {missing}"


@pytest.mark.parametrize("h", HARNESSES, ids=_ids(HARNESSES))
def test_implements_its_protocol(h: Harness) -> None:
    clock = h.clock_factory()
    with h.make(clock) as dev:
        assert dev.protocol == h.protocol
        assert isinstance(dev, PROTOCOLS[h.protocol])
        assert dev.state is State.CLOSED


@pytest.mark.parametrize("h", HARNESSES, ids=_ids(HARNESSES))
def test_lifecycle_transitions_and_close_twice(h: Harness) -> None:
    clock = h.clock_factory()
    with h.make(clock) as dev:
        with pytest.raises(NotConnectedError):
            dev.read()
        with pytest.raises(NotConnectedError):
            dev.activate()
        dev.open()
        assert dev.state is State.INACTIVE
        dev.read()
        dev.activate()
        assert dev.state is State.ACTIVE
        dev.deactivate()
        assert dev.state is State.INACTIVE
        dev.activate()
        dev.close()
        assert dev.state is State.CLOSED
        dev.close()
        assert dev.state is State.CLOSED
        with pytest.raises(NotConnectedError):
            dev.read()


@pytest.mark.parametrize("h", HARNESSES, ids=_ids(HARNESSES))
def test_context_manager_closes(h: Harness) -> None:
    clock = h.clock_factory()
    with h.make(clock) as dev:
        with dev as opened:
            assert opened.state is State.INACTIVE
        assert dev.state is State.CLOSED


def _payload_arrays(sample: object) -> list[np.ndarray]:
    """The float fields of a sample (from its kind's codec fields): NaN when not yet read."""
    kind = next(k for k in all_kinds().values() if isinstance(sample, k.sample_type))
    return [np.asarray(getattr(sample, f.name), dtype=float) for f in kind.fields
            if f.dtype != STR and f.dtype.kind == "f"]


@pytest.mark.parametrize("h", HARNESSES, ids=_ids(HARNESSES))
def test_read_never_invents_zeros(h: Harness) -> None:
    with h.opened() as (dev, clock):
        first = dev.read()
        if first.stamp.status is Status.WAITING_FOR_FIRST_READ:
            assert all(np.isnan(a).all() for a in _payload_arrays(first))
            with pytest.raises(StaleDataError):
                dev.read_latest(10.0)
        sample = h.wait_first_sample(dev, clock)
        assert all(np.isfinite(a).all() for a in _payload_arrays(sample))


@pytest.mark.parametrize("h", HARNESSES, ids=_ids(HARNESSES))
def test_stamps_are_monotonic(h: Harness) -> None:
    with h.opened() as (dev, clock):
        h.wait_first_sample(dev, clock)
        seqs, stamps = [], []
        for _ in range(15):
            s = dev.read().stamp
            assert s.status is Status.OK
            seqs.append(s.seq)
            stamps.append(s.t_host_ns)
            h.advance(clock, h.sample_period_s)
        assert all(b >= a for a, b in zip(seqs, seqs[1:], strict=False))
        assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
        assert seqs[-1] > seqs[0], "no new sample while time passed"
        assert stamps[-1] <= clock.now_ns()


@pytest.mark.parametrize("h", HARNESSES, ids=_ids(HARNESSES))
def test_frozen_device_reads_as_stale(h: Harness) -> None:
    with h.opened() as (dev, clock):
        h.wait_first_sample(dev, clock)
        h.advance(clock, h.sample_period_s)
        dev.read_latest(max_age_s=max(1.0, h.stale_after_s))
        h.freeze(dev)
        h.advance(clock, h.stale_after_s + h.sample_period_s)
        with pytest.raises(StaleDataError):
            dev.read_latest(max_age_s=h.stale_after_s / 2)
        assert dev.state is not State.ERROR  # stale is not a fault: the device stays usable


@pytest.mark.parametrize("h", HARNESSES, ids=_ids(HARNESSES))
def test_injected_fault_surfaces_as_device_error_and_recovers(h: Harness) -> None:
    with h.opened() as (dev, clock):
        h.wait_first_sample(dev, clock)
        dev.activate()
        h.break_(dev)
        with pytest.raises(DeviceError):
            for _ in range(200):  # a real transport may need a few polls to notice
                dev.read()
                h.advance(clock, h.sample_period_s)
        assert dev.state is State.ERROR
        assert dev.last_error is not None
        with pytest.raises(DeviceError):
            dev.read()
        with pytest.raises(LifecycleError):
            dev.activate()
        dev.recover()
        assert dev.state is State.INACTIVE
        h.wait_first_sample(dev, clock)


# -- arm-specific ------------------------------------------------------------------------------
@pytest.mark.parametrize("h", ARM, ids=_ids(ARM))
def test_arm_refuses_commands_unless_active(h: Harness) -> None:
    with h.opened() as (dev, clock):
        zero = np.zeros(len(dev.joint_names))
        state = h.wait_first_sample(dev, clock)
        with pytest.raises(LifecycleError):
            dev.send_velocity(zero)
        with pytest.raises(LifecycleError):
            dev.send_position(state.q)
        dev.stop()  # always allowed
        dev.activate()
        dev.send_velocity(zero)
        dev.deactivate()
        with pytest.raises(LifecycleError):
            dev.send_velocity(zero)


@pytest.mark.parametrize("h", ARM, ids=_ids(ARM))
def test_arm_limits_are_sane_and_enforced(h: Harness) -> None:
    with h.opened() as (dev, clock):
        lim = dev.limits
        n = len(dev.joint_names)
        assert n == 7 and len(lim.names) == 7
        assert np.all(lim.q_min < lim.q_max)
        assert np.all(lim.dq_max > 0) and np.all(lim.dq_max < 10.0), "placeholder velocity limits"
        h.wait_first_sample(dev, clock)
        dev.activate()
        too_fast = np.zeros(n)
        too_fast[0] = 2.0 * lim.dq_max[0]
        with pytest.raises(LimitViolationError):
            dev.send_velocity(too_fast)
        beyond = np.clip(dev.read().q, lim.q_min, lim.q_max)
        beyond[3] = lim.q_max[3] + 0.5
        with pytest.raises(LimitViolationError):
            dev.send_position(beyond)


@pytest.mark.parametrize("h", ARM, ids=_ids(ARM))
def test_arm_watchdog_stops_a_silent_stream(h: Harness) -> None:
    with h.opened() as (dev, clock):
        h.wait_first_sample(dev, clock)
        dev.activate()
        v = np.zeros(7)
        v[3] = -0.1 if dev.read().q[3] > 0.9 else 0.1  # elbow, away from its nearer limit
        dev.send_velocity(v)
        h.advance(clock, 0.5 * dev.watchdog_s)
        assert abs(dev.read().dq[3]) > 0.02, "the arm did not follow the velocity command"
        h.advance(clock, 3.0 * dev.watchdog_s + 0.2)
        q1 = dev.read().q.copy()
        h.advance(clock, 0.3)
        q2 = dev.read().q
        assert np.max(np.abs(q2 - q1)) < 5e-3, "arm still moving after the command stream stopped"


def _bad_commands(n: int) -> dict[str, np.ndarray]:
    nan, inf = np.zeros(n), np.zeros(n)
    nan[2], inf[4] = np.nan, -np.inf
    return {"short": np.zeros(n - 1), "long": np.zeros(n + 1), "2-D": np.zeros((1, n)),
            "scalar": np.zeros(()), "nan": nan, "inf": inf}


@pytest.mark.parametrize("h", ALL_ARMS, ids=_ids(ALL_ARMS))
def test_arm_refuses_bad_commands_alike_and_stops(h: Harness) -> None:
    """Wrong shape, NaN and infinite commands get the one refusal on every arm backend:
    LimitViolationError (a ValueError), the arm stopped, still ACTIVE, nothing moved."""
    with h.opened() as (dev, clock):
        h.wait_first_sample(dev, clock)
        dev.activate()
        n = len(dev.joint_names)
        for what, bad in _bad_commands(n).items():
            for send in (dev.send_velocity, dev.send_position):
                with pytest.raises(LimitViolationError, match="arm stopped") as err:
                    send(bad)
                assert isinstance(err.value, ValueError), what
                assert dev.state is State.ACTIVE, f"{send.__name__}({what}) left {dev.state}"
        if h.extra.get("commandable", True):
            q1 = dev.read().q.copy()
            h.advance(clock, 0.2)
            q2 = dev.read().q
            assert np.max(np.abs(q2 - q1)) < 5e-3, "a refused command moved the arm"
            dev.send_velocity(np.zeros(n))  # a valid command after a refusal is accepted


def _same(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(
            a, b, equal_nan=a.dtype.kind == "f")
    return a == b


@pytest.mark.parametrize("h", HARNESSES, ids=_ids(HARNESSES))
def test_sample_before_the_first_data_is_the_kinds_empty_sample(h: Harness) -> None:
    """Before any data every backend reads its kind's empty sample (``Kind.empty``, in
    tpc_hw.kinds), the fields the device knows beforehand (``Kind.identity``: joint names,
    taxel ids, sensor frame) being the device's: no backend builds its own."""
    kind = all_kinds()[h.protocol]
    clock = h.clock_factory()
    if h.extra.get("never_waits"):  # a replay: its first read is the recording's first sample
        with h.opened() as (dev, clock):
            assert dev.read().stamp.status is Status.OK
        return
    if h.extra.get("cannot_silence"):  # a real peer: the first read is data or the empty one
        with h.opened() as (dev, clock):
            sample = dev.read()
            known = {f: getattr(dev, attr) for f, attr in kind.identity.items()}
        if sample.stamp.status is Status.OK:
            return
    else:
        with h.silent(clock) as dev:  # nothing ever arrives: the device only has its first sample
            dev.open()
            try:
                sample = dev.read()
                known = {f: getattr(dev, attr) for f, attr in kind.identity.items()}
            finally:
                dev.close()
    assert sample.stamp.status is Status.WAITING_FOR_FIRST_READ
    assert sample.stamp.seq == -1 and sample.stamp.t_device_s is None
    assert type(sample) is kind.sample_type
    expected = kind.empty_like(sample.stamp, known)
    differ = [f.name for f in kind.fields
              if not _same(getattr(sample, f.name), getattr(expected, f.name))]
    assert not differ, f"{h.name}: {differ} differ from the {kind.name!r} kind's empty sample"
