"""A small versioned binary codec for the samples and commands that cross a process boundary.

The sample layouts are not written here: each device kind declares its fields and type code
(:mod:`tpc_hw.kinds`), so a new kind is on the wire with no change to this module; only the
command and fault messages are listed here.

Why by hand: the payloads are a handful of fixed-layout numpy arrays; a schema library
(protobuf, flatbuffers, capnp) would add a code generator and a dependency for a few structs,
and pickle is ruled out (it executes code from the wire). Every payload is::

    header  <4s B B H q q d B 3x>   magic b"TPCH", version, type, field count,
                                    seq, t_host_ns, t_device_s (NaN = none), status
    fields  per type, in a fixed order, each either
            array   <B B> dtype code, ndim, then ndim x <I> dims, then the raw little-endian data
            strings <H H> count, byte length, then the UTF-8 strings joined by U+001F

Decoding checks everything before it allocates: magic, version, type, field count, each dtype
and rank against the type's schema, dims against the fixed sizes and against the bytes left,
a cap on elements, consistency between fields (e.g. ``raw`` and ``pressure`` of one length) and
no trailing bytes. Any violation raises :class:`CodecError` (a ProtocolError) with the reason;
callers count and log it and carry on (a daemon never crashes on input).
"""

from __future__ import annotations

import dataclasses
import keyword
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tpc_hw._fast_init import fast_init
from tpc_hw.errors import ProtocolError
from tpc_hw.kinds import KINDS, STR, Field, Kind, all_kinds
from tpc_hw.kinds.base import REGISTRATIONS
from tpc_hw.samples import Stamp, Status

MAGIC = b"TPCH"
VERSION = 1
HEADER = struct.Struct("<4sBBHqqdB3x")
MAX_ELEMENTS = 1 << 16
"""No array in any payload may hold more elements (a skin has a few thousand taxels at most)."""
MAX_STRINGS = 64
MAX_PAYLOAD = 4 << 20

T_ARM_CMD, T_ACCEPTED, T_FAULT = 16, 17, 32

_DTYPES: dict[int, np.dtype] = {
    1: np.dtype("<f8"),
    2: np.dtype("u1"),
    3: np.dtype("<i4"),
    4: np.dtype("<i8"),
    5: np.dtype("?"),
}
_CODES = {dt: code for code, dt in _DTYPES.items()}


class CodecError(ProtocolError):
    """A payload is not a valid tpc-hw message (wrong magic/version/type, truncated, hostile)."""


@fast_init
@dataclass(frozen=True, slots=True)
class ArmCommand:
    """One arm command: ``kind`` velocity (rad/s), position (rad) or stop; ``values`` (n,).

    ``stamp.seq`` is the client's command counter, ``stamp.t_host_ns`` its send time.
    """

    stamp: Stamp
    kind: str
    values: np.ndarray


@fast_init
@dataclass(frozen=True, slots=True)
class Fault:
    """A daemon-side device fault: the device entered ERROR; ``error`` is the exception class."""

    stamp: Stamp
    error: str
    message: str


@dataclass(frozen=True, slots=True)
class AcceptedCommand:
    """An arm command as the daemon accepted it, republished on ``.../cmd_accepted`` so that a
    recorder holds who moved the arm: ``client`` is the owner's client id, ``session`` the
    daemon's session id (``""`` for a stop, which any peer may send). ``stamp.seq`` is the
    client's command counter, ``stamp.t_host_ns`` the daemon's time of acceptance."""

    stamp: Stamp
    kind: str
    values: np.ndarray
    client: str
    session: str


ARM_KINDS = ("velocity", "position", "stop")

T_TOUCH, T_SKIN, T_IMU, T_JOINTS = 1, 2, 3, 4
"""The sample type codes of the first four kinds (each kind declares its ``code``)."""

_MESSAGES: dict[int, tuple[type, tuple[Field, ...]]] = {
    T_ARM_CMD: (ArmCommand, (
        Field("kind", STR, (1,), "", "velocity, position or stop"),
        Field("values", "<f8", ("j",), "rad/s or rad", "one per joint"),
    )),
    T_ACCEPTED: (AcceptedCommand, (
        Field("kind", STR, (1,), "", "velocity, position or stop"),
        Field("values", "<f8", ("j",), "rad/s or rad", "one per joint"),
        Field("client", STR, (1,), "", "owner's client id"),
        Field("session", STR, (1,), "", "daemon session id, empty for a stop"),
    )),
    T_FAULT: (Fault, (
        Field("error", STR, (1,), "", "exception class"),
        Field("message", STR, (1,), "", ""),
    )),
}
"""The non-sample payloads (commands, faults): codes 16 and up."""

Schema = tuple[type, tuple[Field, ...], "Kind | None"]


@dataclass(frozen=True, slots=True)
class _Slot:
    """One field as the encoder and decoder walk it, precomputed once per schema from its
    :class:`Field` (schema data only, never anything of a payload)."""

    name: str
    dtype: np.dtype | None  # None: strings
    code: int  # the wire's dtype code (0 for strings)
    ndim: int
    shape: tuple
    one_string: bool
    dims: struct.Struct | None  # ndim x <I>
    head: struct.Struct | None  # <B B> + ndim x <I> (the encoder's field header)
    itemsize: int
    is_bool: bool
    checks: tuple[tuple[int, int | str], ...]
    """(axis, expected size or shared-size name) for every axis of the shape spec that is
    not ``None``, in axis order."""


def _slots(fields: tuple[Field, ...]) -> tuple[_Slot, ...]:
    out = []
    for f in fields:
        checks = tuple((i, s if isinstance(s, str) else int(s)) for i, s in enumerate(f.shape)
                       if s is not None)
        if isinstance(f.dtype, str):
            out.append(_Slot(f.name, None, 0, 1, f.shape, f.shape == (1,), None, None, 0,
                             False, checks))
            continue
        dt, nd = f.dtype, len(f.shape)
        out.append(_Slot(f.name, dt, _CODES[dt], nd, f.shape, False, struct.Struct(f"<{nd}I"),
                         struct.Struct(f"<BB{nd}I"), dt.itemsize, dt.kind == "b", checks))
    return tuple(out)


@dataclass(frozen=True, slots=True)
class _Plan:
    """How one payload type is encoded and decoded (precomputed from its schema)."""

    code: int
    cls: type
    kind: Kind | None
    slots: tuple[_Slot, ...]
    positional: bool
    """The class takes ``stamp`` then the fields in wire order as positional arguments."""
    encoder: Callable[[Any], list]
    """``obj`` -> the payload's parts (header, then per field its header and data) to join:
    :func:`_compile_encoder`'s function for this type, or :func:`_encode_generic`."""


def _positional(cls: type, fields: tuple[Field, ...]) -> bool:
    if not dataclasses.is_dataclass(cls):
        return False
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    return names == ["stamp", *(f.name for f in fields)]


class _Tables:
    """Type code -> (class, fields, kind) for every registered kind and the messages, and the
    precomputed plans; rebuilt when a kind is registered or removed (so a new kind needs no
    codec change). Built from schema data only: no payload changes them."""

    def __init__(self) -> None:
        self._registrations = -1
        self._n_kinds = -1
        self.by_code: dict[int, Schema] = {}
        self.plans: dict[int, _Plan] = {}
        self.plan_of: dict[type, _Plan] = {}

    def get(self) -> _Tables:
        if REGISTRATIONS[0] != self._registrations or len(KINDS) != self._n_kinds:
            self._build()
        return self

    def _build(self) -> None:
        all_kinds()  # the built-in kinds, imported once
        registrations, n_kinds = REGISTRATIONS[0], len(KINDS)
        by_code: dict[int, Schema] = {t: (cls, f, None) for t, (cls, f) in _MESSAGES.items()}
        for kind in KINDS.values():
            if kind.code:
                by_code[kind.code] = (kind.sample_type, kind.fields, kind)
        plans = {}
        for t, (cls, f, k) in by_code.items():
            slots = _slots(f)
            plans[t] = _Plan(t, cls, k, slots, _positional(cls, f), _compile_encoder(t, cls, slots))
        self.by_code = by_code
        self.plans = plans
        self.plan_of = {p.cls: p for p in plans.values()}
        self._registrations, self._n_kinds = registrations, n_kinds


_TABLES = _Tables()


def type_name(t: int) -> str:
    """The class name of payload type ``t`` (``"?"`` when unknown)."""
    entry = _TABLES.get().by_code.get(t)
    return entry[0].__name__ if entry else "?"


HEADER_TEXT = ("header <4sBBHqqdB3x>: magic TPCH, version, type, nfields, seq, t_host_ns, "
               "t_device_s (NaN: none), status; arrays <BB dims..I> raw little-endian; "
               "strings <HH> count, bytes, UTF-8 joined by U+001F")


def schema_text(name: str) -> str:
    """The schema text of the payload class ``name`` (what a recording stores beside its data),
    generated from the kind's (or message's) fields."""
    for cls, fields, kind in _TABLES.get().by_code.values():
        if cls.__name__ == name:
            if kind is not None:
                return f"{HEADER_TEXT}\n{kind.schema_text()}"
            lines = [f"{name}: stamp"] + [
                f"  {f.name}: {'str' if f.dtype == STR else np.dtype(f.dtype).str} "
                f"({','.join('*' if d is None else str(d) for d in f.shape)})"
                + (f" [{f.unit}]" if f.unit else "") for f in fields]
            return f"{HEADER_TEXT}\n" + "\n".join(lines) + "\n"
    raise CodecError(f"no codec for {name}")


def _plan_of(obj: object) -> _Plan:
    try:
        return _TABLES.get().plan_of[type(obj)]
    except KeyError:
        raise CodecError(f"no codec for {type(obj).__name__}") from None


def type_code(obj: object) -> int:
    return _plan_of(obj).code


def restamp(obj: Any, stamp: Stamp) -> Any:
    """``obj`` (a sample or message of this codec) with ``stamp`` instead of its own; the
    other fields are the same objects (as :func:`dataclasses.replace` gives, at less cost)."""
    plan = _plan_of(obj)
    if plan.positional:
        return plan.cls(stamp, *[getattr(obj, f.name) for f in plan.slots])
    return dataclasses.replace(obj, stamp=stamp)


# -- encoding ---------------------------------------------------------------------------------
SEP = "\x1f"


_STRING_PARTS: dict[int, tuple[tuple[str, ...], bytes]] = {}
"""Encoded strings fields by the identity of their tuple (kept alive here, so the id is not
reused): a driver sends the same ``names`` tuple with every sample. Only tuples of exact
``str`` items are kept (immutable, so their bytes cannot change); a cache of our own output,
never of a received payload."""
_MAX_STRING_PARTS = 64


def _enc_strings(value: object, out: list) -> None:
    hit = _STRING_PARTS.get(id(value))
    if hit is not None and hit[0] is value:
        out.append(hit[1])
        return
    items = (value,) if isinstance(value, str) else tuple(value)  # type: ignore[arg-type]
    texts = [x if type(x) is str else str(x) for x in items]
    joined = SEP.join(texts)
    blob = joined.encode()
    # an item holding U+001F would add a separator: the joined text counts one per gap
    if len(blob) > 0xFFFF or (texts and joined.count(SEP) != len(texts) - 1):
        raise CodecError("strings too long or containing U+001F")
    part = _U16x2.pack(len(texts), len(blob)) + blob
    out.append(part)
    if type(value) is tuple and all(type(x) is str for x in value):
        if len(_STRING_PARTS) >= _MAX_STRING_PARTS:
            _STRING_PARTS.clear()
        _STRING_PARTS[id(value)] = (value, part)


def _encode_generic(code: int, slots: tuple[_Slot, ...], obj: Any) -> list:
    """The parts of ``obj``'s payload, walking the fields (the reference the generated
    encoders follow line by line)."""
    stamp: Stamp = obj.stamp
    t_dev = stamp.t_device_s
    out: list = [HEADER.pack(MAGIC, VERSION, code, len(slots), int(stamp.seq),
                             int(stamp.t_host_ns), math.nan if t_dev is None else float(t_dev),
                             int(stamp.status))]
    for f in slots:
        value = getattr(obj, f.name)
        if f.head is None:
            _enc_strings(value, out)
            continue
        # an ndarray of the wire's dtype goes as it is (its buffer is joined by encode());
        # anything else is converted first
        if type(value) is not np.ndarray or value.dtype is not f.dtype:
            value = np.ascontiguousarray(value, dtype=f.dtype)
        shape = value.shape
        if len(shape) != f.ndim:
            raise CodecError(f"expected a {f.ndim}-D array, got shape {shape}")
        out += (f.head.pack(f.code, f.ndim, *shape), value)
    return out


def _compile_encoder(code: int, cls: type, slots: tuple[_Slot, ...]) -> Callable[[Any], list]:
    """:func:`_encode_generic` unrolled for one payload type, as Python source compiled once
    per schema (as :mod:`dataclasses` builds ``__init__``). Why: CPython specialises each
    attribute access and call site of a function to the types it meets; in the one generic
    loop every site sees every field and stays generic, in a function per type each site sees
    one field (measured: skin encode 5.0 -> 3.8 us CPU). Built from schema data only (names,
    dtypes, sizes); a field whose name is not an identifier keeps the generic walk."""
    if not all(f.name.isidentifier() and not keyword.iskeyword(f.name) for f in slots):
        return lambda obj: _encode_generic(code, slots, obj)
    env: dict[str, Any] = {"HEADER": HEADER, "MAGIC": MAGIC, "VERSION": VERSION, "nan": math.nan,
                           "ndarray": np.ndarray, "ascontiguousarray": np.ascontiguousarray,
                           "CodecError": CodecError, "_enc_strings": _enc_strings}
    src = ["def encode(obj):",
           "    stamp = obj.stamp",
           "    t_dev = stamp.t_device_s",
           f"    out = [HEADER.pack(MAGIC, VERSION, {code}, {len(slots)}, int(stamp.seq), "
           "int(stamp.t_host_ns), nan if t_dev is None else float(t_dev), int(stamp.status))]"]
    for i, f in enumerate(slots):
        if f.head is None:
            src.append(f"    _enc_strings(obj.{f.name}, out)")
            continue
        env[f"dtype_{i}"], env[f"head_{i}"] = f.dtype, f.head.pack
        src += [f"    value = obj.{f.name}",
                f"    if type(value) is not ndarray or value.dtype is not dtype_{i}:",
                f"        value = ascontiguousarray(value, dtype=dtype_{i})",
                "    shape = value.shape",
                f"    if len(shape) != {f.ndim}:",
                f"        raise CodecError(f'expected a {f.ndim}-D array, got shape {{shape}}')",
                f"    out += (head_{i}({f.code}, {f.ndim}, *shape), value)"]
    src.append("    return out")
    exec(compile("\n".join(src), f"<tpc_hw codec: encode {cls.__name__}>", "exec"), env)
    return env["encode"]  # type: ignore[no-any-return]


def encode(obj: object) -> bytes:
    """The payload of a sample, an :class:`ArmCommand` or a :class:`Fault`."""
    parts = _plan_of(obj).encoder(obj)
    try:
        return b"".join(parts)
    except TypeError:  # an array that is not C-contiguous has no flat buffer: copy it
        return b"".join([np.ascontiguousarray(x) if type(x) is np.ndarray else x for x in parts])


# -- decoding ---------------------------------------------------------------------------------
_STATUSES = tuple(Status)
_U8x2 = struct.Struct("<BB")
_U16x2 = struct.Struct("<HH")
_BOOL_OK = bytes(range(2))


def _truncated(what: str, need: int, left: int) -> CodecError:
    return CodecError(f"truncated payload: {what} needs {need} bytes, {left} left")


def _dec_array(buf: bytes, pos: int, f: _Slot) -> tuple[np.ndarray, int]:
    n = len(buf)
    name = f.name
    if pos + 2 > n:
        raise _truncated(name, 2, n - pos)
    code, got_ndim = _U8x2.unpack_from(buf, pos)
    pos += 2
    if code != f.code:  # (never compare dtypes to None: numpy reads None as float64)
        raise CodecError(f"field {name!r}: dtype code {code}, expected {f.code}")
    if got_ndim != f.ndim:
        raise CodecError(f"field {name!r}: {got_ndim}-D, expected {f.ndim}-D")
    dims_s: struct.Struct = f.dims  # type: ignore[assignment]
    if pos + dims_s.size > n:
        raise _truncated(name, dims_s.size, n - pos)
    dims = dims_s.unpack_from(buf, pos)
    pos += dims_s.size
    count = 1
    for d in dims:
        count *= d
    if count > MAX_ELEMENTS:
        raise CodecError(f"field {name!r}: {count} elements exceeds the cap {MAX_ELEMENTS}")
    end = pos + count * f.itemsize
    if end > n:
        raise _truncated(name, end - pos, n - pos)
    if f.is_bool and buf[pos:end].translate(None, _BOOL_OK):
        raise CodecError(f"field {name!r}: boolean bytes other than 0/1")
    # a copy: the sample owns writable, aligned arrays that share nothing with the payload
    arr = np.frombuffer(buf, f.dtype, count, pos).copy()  # (positional: numpy parses them faster)
    return (arr if f.ndim == 1 else arr.reshape(dims)), end


def _dec_strings(buf: bytes, pos: int, name: str) -> tuple[tuple[str, ...], int]:
    n = len(buf)
    if pos + 4 > n:
        raise _truncated(name, 4, n - pos)
    count, size = _U16x2.unpack_from(buf, pos)
    pos += 4
    if count > MAX_STRINGS:
        raise CodecError(f"field {name!r}: {count} strings exceeds the cap {MAX_STRINGS}")
    if pos + size > n:
        raise _truncated(name, size, n - pos)
    # decoded afresh every time: no cache whose content one payload could set for the next
    try:
        out = tuple(buf[pos:pos + size].decode().split(SEP)) if count else ()
    except UnicodeDecodeError as exc:
        raise CodecError(f"field {name!r}: not UTF-8") from exc
    if len(out) != count:
        raise CodecError(f"field {name!r}: {len(out)} strings, header says {count}")
    return out, pos + size


def _header(buf: bytes, count_fields: bool) -> tuple[_Plan, Stamp]:
    """Validate and parse the header: magic, version, type, the field count (when
    ``count_fields``: a receiver that only peeks leaves the body to :func:`decode`), status."""
    if len(buf) < HEADER.size:
        raise CodecError(f"truncated payload: {len(buf)} bytes, header needs {HEADER.size}")
    magic, version, t, nfields, seq, t_host_ns, t_dev, status = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise CodecError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise CodecError(f"unsupported codec version {version} (this build reads {VERSION})")
    plan = _TABLES.get().plans.get(t)
    if plan is None:
        raise CodecError(f"unknown payload type {t}")
    if count_fields and nfields != len(plan.slots):
        raise CodecError(f"{plan.cls.__name__}: {nfields} fields, expected {len(plan.slots)}")
    if status >= len(_STATUSES):
        raise CodecError(f"unknown status {status}")
    return plan, Stamp(seq, t_host_ns, None if math.isnan(t_dev) else t_dev, _STATUSES[status])


def peek_header(payload: bytes) -> tuple[int, Stamp]:
    """Validate and parse only the header: (type code, stamp). The body is checked by
    :func:`decode`; this lets a receiver store a payload cheaply and decode it when read."""
    plan, stamp = _header(payload, False)
    return plan.code, stamp


def decode(payload: bytes | bytearray | memoryview) -> object:
    """Parse a payload back into its sample/command; :class:`CodecError` on anything wrong."""
    buf = payload if type(payload) is bytes else bytes(payload)
    if len(buf) > MAX_PAYLOAD:
        raise CodecError(f"payload of {len(buf)} bytes exceeds the cap {MAX_PAYLOAD}")
    plan, stamp = _header(buf, True)
    cls, fields = plan.cls, plan.slots
    pos = HEADER.size
    values: list[object] = []
    sizes: dict[str, int] = {}
    for f in fields:
        if f.head is None:
            value, pos = _dec_strings(buf, pos, f.name)
            got: tuple[int, ...] = (len(value),)
        else:
            value, pos = _dec_array(buf, pos, f)
            got = value.shape
        for axis, want in f.checks:
            have = got[axis]
            if type(want) is int:
                if have != want:
                    raise CodecError(f"field {f.name!r}: size {have}, expected {want}")
            elif sizes.setdefault(want, have) != have:  # type: ignore[arg-type]
                raise CodecError(f"field {f.name!r}: size {have} inconsistent with "
                                 f"{sizes[want]}")  # type: ignore[index]
        values.append(value[0] if f.one_string else value)  # a one-string field: a plain str
    if pos != len(buf):
        raise CodecError(f"{len(buf) - pos} trailing bytes after {cls.__name__}")
    kind = plan.kind
    if kind is not None and kind.check is not None:
        try:
            kind.check({f.name: v for f, v in zip(fields, values, strict=True)}, sizes)
        except ValueError as exc:
            raise CodecError(str(exc)) from None
    if plan.code in (T_ARM_CMD, T_ACCEPTED) and values[0] not in ARM_KINDS:  # 0: "kind"
        raise CodecError(f"{cls.__name__}: unknown kind {values[0]!r}")
    if plan.positional:
        return cls(stamp, *values)
    return cls(stamp=stamp, **{f.name: v for f, v in zip(fields, values, strict=True)})


class RejectCounter:
    """Counts rejected payloads per reason (first words) and keeps the last message."""

    def __init__(self) -> None:
        self.total = 0
        self.by_reason: dict[str, int] = {}
        self.last = ""

    def add(self, exc: Exception) -> None:
        self.total += 1
        reason = " ".join(str(exc).split()[:2])
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
        self.last = str(exc)
