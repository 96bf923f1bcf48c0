"""``fast_init`` gives the sample and stamp classes an ``__init__`` that behaves as the one
``@dataclass(frozen=True, slots=True)`` generates: same fields, defaults, keyword use, errors
and immutability; classes it could not reproduce are refused."""

from __future__ import annotations

import dataclasses
import pickle
from dataclasses import InitVar, dataclass, field

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tpc_hw._fast_init import fast_init
from tpc_hw.kinds import all_kinds
from tpc_hw.samples import Stamp, Status
from tpc_hw.transport import codec


def _record(fast: bool) -> type:
    """The same four-field record, with the generated ``__init__`` or :func:`fast_init`'s."""

    @dataclass(frozen=True, slots=True)
    class Record:
        a: int
        b: object
        c: tuple = ()
        d: Status = Status.OK

    return fast_init(Record) if fast else Record


_Generated, _Fast = _record(False), _record(True)


def _fields(obj: object) -> tuple:
    return tuple(getattr(obj, f.name) for f in dataclasses.fields(obj))  # type: ignore[arg-type]


@given(st.integers(), st.one_of(st.none(), st.text()), st.data())
def test_fast_init_stores_what_the_generated_init_stores(a: int, b: object, data: st.DataObject
                                                         ) -> None:
    extra = data.draw(st.sampled_from([(), ((1, 2),), ((3,), Status.ERROR)]))
    assert _fields(_Fast(a, b, *extra)) == _fields(_Generated(a, b, *extra))
    assert _fields(_Fast(b=b, a=a)) == _fields(_Generated(b=b, a=a))


@pytest.mark.parametrize("args, kwargs", [((), {}), ((1,), {}), ((1, 2, 3, 4, 5), {}),
                                          ((1, 2), {"a": 1}), ((1, 2), {"e": 0})])
def test_fast_init_refuses_what_the_generated_init_refuses(args: tuple, kwargs: dict) -> None:
    with pytest.raises(TypeError):
        _Generated(*args, **kwargs)
    with pytest.raises(TypeError):
        _Fast(*args, **kwargs)


def test_a_stamp_stays_frozen_comparable_and_picklable() -> None:
    s = Stamp(3, 4, 0.5, Status.PARTIAL)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seq = 5  # type: ignore[misc]
    assert s == Stamp(seq=3, t_host_ns=4, t_device_s=0.5, status=Status.PARTIAL)
    assert pickle.loads(pickle.dumps(s)) == s and hash(s) == hash(Stamp(3, 4, 0.5, Status.PARTIAL))
    assert Stamp(1, 2) == Stamp(1, 2, None, Status.OK)


def test_the_built_in_samples_use_it_and_keep_their_fields_through_the_codec() -> None:
    for name in ("arm", "skin", "touchpads", "imu", "ft"):
        cls = all_kinds()[name].sample_type
        assert "<tpc_hw fast_init" in cls.__init__.__code__.co_filename, cls.__name__
    cmd = codec.decode(codec.encode(codec.ArmCommand(Stamp(1, 2), "velocity", np.ones(7))))
    assert cmd.kind == "velocity" and np.array_equal(cmd.values, np.ones(7))  # type: ignore[attr-defined]


def _refused(make: object) -> None:
    with pytest.raises(TypeError, match="fast_init"):
        make()  # type: ignore[operator]


def test_classes_it_cannot_reproduce_are_refused() -> None:
    def not_frozen() -> None:
        @dataclass(slots=True)
        class A:
            a: int
        fast_init(A)

    def not_slotted() -> None:
        @dataclass(frozen=True)
        class A:
            a: int
        fast_init(A)

    def post_init() -> None:
        @dataclass(frozen=True, slots=True)
        class A:
            a: int

            def __post_init__(self) -> None:
                pass
        fast_init(A)

    def factory() -> None:
        @dataclass(frozen=True, slots=True)
        class A:
            a: list = field(default_factory=list)
        fast_init(A)

    def init_var() -> None:
        @dataclass(frozen=True, slots=True)
        class A:
            a: int
            b: InitVar[int] = 0
        fast_init(A)

    def kw_only() -> None:
        @dataclass(frozen=True, slots=True, kw_only=True)
        class A:
            a: int
        fast_init(A)

    for make in (not_frozen, not_slotted, post_init, factory, init_var, kw_only):
        _refused(make)
