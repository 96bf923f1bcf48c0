"""The codec's generated per-type encoders (its fast path) write exactly the documented wire
bytes, the same as the generic field walk, for every payload type and every way a caller may
hand over its arrays (contiguous, Fortran-ordered, strided views, lists, other dtypes), and
refuse what the generic walk refuses with the same error."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.samples import JointState, Stamp, Status
from tpc_hw.transport import codec

PLANS = sorted(codec._TABLES.get().plans.values(), key=lambda p: p.code)
TEXT = st.text(st.characters(blacklist_characters="\x1f", blacklist_categories=("Cs",)),
               max_size=6)


def _reference(obj: object, code: int, slots: tuple) -> bytes:
    """The wire format as the codec's docstring states it, written out independently."""
    s: Stamp = obj.stamp  # type: ignore[attr-defined]
    t_dev = math.nan if s.t_device_s is None else s.t_device_s
    out = [struct.pack("<4sBBHqqdB3x", b"TPCH", 1, code, len(slots), s.seq, s.t_host_ns,
                       t_dev, int(s.status))]
    for f in slots:
        value = getattr(obj, f.name)
        if f.dtype is None:
            items = (value,) if isinstance(value, str) else tuple(value)
            blob = "\x1f".join(items).encode()
            out.append(struct.pack("<HH", len(items), len(blob)) + blob)
        else:
            arr = np.asarray(value, dtype=f.dtype)
            out.append(struct.pack(f"<BB{arr.ndim}I", f.code, arr.ndim, *arr.shape))
            out.append(arr.astype(arr.dtype.newbyteorder("<")).tobytes(order="C"))
    return b"".join(out)


def _as_given(arr: np.ndarray, how: str) -> object:
    """``arr`` as a caller might pass it: same values, another layout or container."""
    if how == "fortran":
        return np.asfortranarray(arr)
    if how == "strided":  # a view of every other element of a larger array
        big = np.repeat(arr[..., None], 2, axis=-1) if arr.ndim else arr
        return big[..., 0] if arr.ndim else big
    if how == "list" and (arr.size or arr.ndim == 1):  # (an empty list loses the rank)
        return arr.tolist()
    if how == "bigendian" and arr.dtype.kind in "fi":
        return arr.astype(arr.dtype.newbyteorder(">"))
    return arr


@st.composite
def payload_objects(draw: st.DrawFn) -> tuple[object, codec._Plan]:
    plan = draw(st.sampled_from(PLANS))
    shared: dict[str, int] = {}
    values: dict[str, object] = {}
    for f in plan.slots:
        if f.dtype is None:
            if f.one_string:
                values[f.name] = draw(TEXT)
            else:
                n = f.shape[0] if isinstance(f.shape[0], int) else draw(st.integers(0, 4))
                values[f.name] = tuple(draw(st.lists(TEXT, min_size=n, max_size=n)))
            continue
        shape = tuple(s if isinstance(s, int) else
                      shared.setdefault(s, draw(st.integers(0, 6))) if isinstance(s, str) else
                      draw(st.integers(0, 4)) for s in f.shape)
        seed = draw(st.integers(0, 2**32 - 1))
        rng = np.random.default_rng(seed)
        if f.dtype.kind == "f":
            arr = rng.normal(size=shape).astype(f.dtype)
        elif f.dtype.kind == "b":
            arr = rng.random(shape) > 0.5
        else:
            info = np.iinfo(f.dtype)
            arr = rng.integers(max(info.min, -1000), min(info.max, 1000), size=shape,
                               endpoint=True).astype(f.dtype)
        how = draw(st.sampled_from(["plain", "fortran", "strided", "list", "bigendian"]))
        values[f.name] = _as_given(arr, how)
    stamp = Stamp(draw(st.integers(-2**63, 2**63 - 1)), draw(st.integers(-2**63, 2**63 - 1)),
                  draw(st.one_of(st.none(), st.floats(allow_nan=False))),
                  draw(st.sampled_from(list(Status))))
    return plan.cls(stamp=stamp, **values), plan


@settings(max_examples=400, deadline=None)
@given(payload_objects())
def test_the_generated_encoders_write_the_documented_bytes(case: tuple) -> None:
    obj, plan = case
    fast = codec.encode(obj)
    assert fast == _reference(obj, plan.code, plan.slots)
    generic = codec._encode_generic(plan.code, plan.slots, obj)
    assert fast == b"".join(np.ascontiguousarray(x) if isinstance(x, np.ndarray) else x
                            for x in generic)


@pytest.mark.parametrize("plan", [p for p in PLANS if any(f.dtype is not None for f in p.slots)],
                         ids=lambda p: p.cls.__name__)
def test_a_wrong_rank_is_refused_with_the_generic_walks_error(plan: codec._Plan) -> None:
    arrays = [f for f in plan.slots if f.dtype is not None]
    values = {f.name: ("x" if f.one_string else ("x",)) if f.dtype is None else
              np.zeros((1,) * f.ndim, dtype=f.dtype) for f in plan.slots}
    bad = arrays[0]
    values[bad.name] = np.zeros((1,) * (bad.ndim + 1), dtype=bad.dtype)
    obj = plan.cls(stamp=Stamp(1, 2), **values)
    with pytest.raises(codec.CodecError) as fast:
        codec.encode(obj)
    with pytest.raises(codec.CodecError) as generic:
        codec._encode_generic(plan.code, plan.slots, obj)
    assert str(fast.value) == str(generic.value) and "-D array" in str(fast.value)


def _joint_state(names: object) -> JointState:
    return JointState(Stamp(1, 2), np.zeros(2), np.ones(2), names)  # type: ignore[arg-type]


def test_a_names_tuple_sent_again_gives_the_same_bytes_and_a_list_is_read_afresh() -> None:
    # the encoded strings of a tuple are kept by its identity (a driver's names tuple);
    # a mutable list is encoded from its items every time
    names = ("a", "b")
    first = codec.encode(_joint_state(names))
    assert codec.encode(_joint_state(names)) == first
    assert codec.decode(first).names == ("a", "b")  # type: ignore[attr-defined]
    mutable = ["a", "b"]
    assert codec.encode(_joint_state(mutable)) == first
    mutable[1] = "c"
    assert codec.decode(codec.encode(_joint_state(mutable))).names == ("a", "c")  # type: ignore[attr-defined]


def test_a_str_subclass_in_a_tuple_is_encoded_by_its_str_every_time() -> None:
    class Shown(str):
        def __str__(self) -> str:
            return "shown"

    names = (Shown("a"), "b")
    for _ in range(2):
        assert codec.decode(codec.encode(_joint_state(names))).names == ("shown", "b")  # type: ignore[attr-defined]


def test_the_kept_strings_stay_bounded_over_many_distinct_tuples() -> None:
    for i in range(500):
        codec.encode(_joint_state((f"j{i}", "x")))
    assert len(codec._STRING_PARTS) <= codec._MAX_STRING_PARTS
