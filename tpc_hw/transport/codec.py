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

import math
import struct
from dataclasses import dataclass

import numpy as np

from tpc_hw.errors import ProtocolError
from tpc_hw.kinds import KINDS, STR, Field, Kind, all_kinds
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


@dataclass(frozen=True, slots=True)
class ArmCommand:
    """One arm command: ``kind`` velocity (rad/s), position (rad) or stop; ``values`` (n,).

    ``stamp.seq`` is the client's command counter, ``stamp.t_host_ns`` its send time.
    """

    stamp: Stamp
    kind: str
    values: np.ndarray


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
    """One field as the encoder and decoder walk it (precomputed from a :class:`Field`)."""

    name: str
    dtype: np.dtype | None  # None: strings
    ndim: int
    shape: tuple
    one_string: bool


def _slots(fields: tuple[Field, ...]) -> tuple[_Slot, ...]:
    out = []
    for f in fields:
        is_str = isinstance(f.dtype, str)
        out.append(_Slot(f.name, None if is_str else f.dtype, len(f.shape), f.shape,
                         is_str and f.shape == (1,)))
    return tuple(out)


class _Tables:
    """Type code -> (class, fields, kind) for every registered kind and the messages; rebuilt
    when a kind is registered at run time (so a new kind needs no codec change)."""

    def __init__(self) -> None:
        self._n_kinds = -1
        self.by_code: dict[int, Schema] = {}
        self.slots: dict[int, tuple[_Slot, ...]] = {}
        self.code_of: dict[type, int] = {}

    def get(self) -> _Tables:
        if self._n_kinds < 0:
            all_kinds()  # the built-in kinds, imported once
        if len(KINDS) != self._n_kinds:
            kinds = dict(KINDS)
            by_code: dict[int, Schema] = {t: (cls, f, None) for t, (cls, f) in _MESSAGES.items()}
            for kind in kinds.values():
                if kind.code:
                    by_code[kind.code] = (kind.sample_type, kind.fields, kind)
            self.by_code = by_code
            self.slots = {t: _slots(f) for t, (_c, f, _k) in by_code.items()}
            self.code_of = {cls: t for t, (cls, _f, _k) in by_code.items()}
            self._n_kinds = len(kinds)
        return self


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


def type_code(obj: object) -> int:
    try:
        return _TABLES.get().code_of[type(obj)]
    except KeyError:
        raise CodecError(f"no codec for {type(obj).__name__}") from None


# -- encoding ---------------------------------------------------------------------------------
def _enc_array(value: object, dtype: np.dtype, ndim: int, out: list[bytes]) -> None:
    arr = np.ascontiguousarray(value, dtype=dtype)
    if arr.ndim != ndim:
        raise CodecError(f"expected a {ndim}-D array, got shape {arr.shape}")
    out.append(struct.pack(f"<BB{ndim}I", _CODES[dtype], ndim, *arr.shape))
    out.append(arr.tobytes())


SEP = "\x1f"


def _enc_strings(value: object, out: list[bytes]) -> None:
    items = (value,) if isinstance(value, str) else tuple(value)  # type: ignore[arg-type]
    blob = SEP.join(str(x) for x in items).encode()
    if len(blob) > 0xFFFF or any(SEP in str(x) for x in items):
        raise CodecError("strings too long or containing U+001F")
    out.append(struct.pack("<HH", len(items), len(blob)))
    out.append(blob)


def encode(obj: object) -> bytes:
    """The payload of a sample, an :class:`ArmCommand` or a :class:`Fault`."""
    t = type_code(obj)
    fields = _TABLES.slots[t]
    stamp: Stamp = obj.stamp  # type: ignore[attr-defined]
    t_dev = math.nan if stamp.t_device_s is None else float(stamp.t_device_s)
    out = [HEADER.pack(MAGIC, VERSION, t, len(fields), int(stamp.seq), int(stamp.t_host_ns),
                       t_dev, int(stamp.status))]
    for f in fields:
        value = getattr(obj, f.name)
        if f.dtype is None:
            _enc_strings(value, out)
        else:
            _enc_array(value, f.dtype, f.ndim, out)
    return b"".join(out)


# -- decoding ---------------------------------------------------------------------------------
_STATUSES = tuple(Status)
_U8x2 = struct.Struct("<BB")
_U16x2 = struct.Struct("<HH")
_DIMS = {n: struct.Struct(f"<{n}I") for n in (1, 2, 3)}
_BOOL_OK = bytes(range(2))


def _truncated(what: str, need: int, left: int) -> CodecError:
    return CodecError(f"truncated payload: {what} needs {need} bytes, {left} left")


def _dec_array(buf: bytes, pos: int, name: str, dtype: np.dtype, ndim: int
               ) -> tuple[np.ndarray, int]:
    n = len(buf)
    if pos + 2 > n:
        raise _truncated(name, 2, n - pos)
    code, got_ndim = _U8x2.unpack_from(buf, pos)
    pos += 2
    if code != _CODES[dtype]:  # (never compare dtypes to None: numpy reads None as float64)
        raise CodecError(f"field {name!r}: dtype code {code}, expected {_CODES[dtype]}")
    if got_ndim != ndim:
        raise CodecError(f"field {name!r}: {got_ndim}-D, expected {ndim}-D")
    dims_s = _DIMS[ndim]
    if pos + dims_s.size > n:
        raise _truncated(name, dims_s.size, n - pos)
    dims = dims_s.unpack_from(buf, pos)
    pos += dims_s.size
    count = 1
    for d in dims:
        count *= d
    if count > MAX_ELEMENTS:
        raise CodecError(f"field {name!r}: {count} elements exceeds the cap {MAX_ELEMENTS}")
    nbytes = count * dtype.itemsize
    if pos + nbytes > n:
        raise _truncated(name, nbytes, n - pos)
    if dtype.kind == "b" and buf[pos:pos + nbytes].translate(None, _BOOL_OK):
        raise CodecError(f"field {name!r}: boolean bytes other than 0/1")
    arr = np.frombuffer(buf, dtype=dtype, count=count, offset=pos).reshape(dims).copy()
    return arr, pos + nbytes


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


def peek_header(payload: bytes) -> tuple[int, Stamp]:
    """Validate and parse only the header: (type code, stamp). The body is checked by
    :func:`decode`; this lets a receiver store a payload cheaply and decode it when read."""
    if len(payload) < HEADER.size:
        raise CodecError(f"truncated payload: {len(payload)} bytes, header needs {HEADER.size}")
    magic, version, t, _n, seq, t_host_ns, t_dev, status = HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise CodecError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise CodecError(f"unsupported codec version {version} (this build reads {VERSION})")
    if t not in _TABLES.get().by_code:
        raise CodecError(f"unknown payload type {t}")
    if status >= len(_STATUSES):
        raise CodecError(f"unknown status {status}")
    return t, Stamp(seq, t_host_ns, None if math.isnan(t_dev) else t_dev, _STATUSES[status])


def decode(payload: bytes | bytearray | memoryview) -> object:
    """Parse a payload back into its sample/command; :class:`CodecError` on anything wrong."""
    buf = payload if type(payload) is bytes else bytes(payload)
    if len(buf) > MAX_PAYLOAD:
        raise CodecError(f"payload of {len(buf)} bytes exceeds the cap {MAX_PAYLOAD}")
    if len(buf) < HEADER.size:
        raise CodecError(f"truncated payload: {len(buf)} bytes, header needs {HEADER.size}")
    magic, version, t, nfields, seq, t_host_ns, t_dev, status = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise CodecError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise CodecError(f"unsupported codec version {version} (this build reads {VERSION})")
    tables = _TABLES.get()
    schema = tables.by_code.get(t)
    if schema is None:
        raise CodecError(f"unknown payload type {t}")
    cls, _fields, kind = schema
    fields = tables.slots[t]
    if nfields != len(fields):
        raise CodecError(f"{cls.__name__}: {nfields} fields, expected {len(fields)}")
    if status >= len(_STATUSES):
        raise CodecError(f"unknown status {status}")
    stamp = Stamp(seq, t_host_ns, None if math.isnan(t_dev) else t_dev, _STATUSES[status])
    pos = HEADER.size
    values: dict[str, object] = {}
    sizes: dict[str, int] = {}
    for f in fields:
        name = f.name
        if f.dtype is None:
            value, pos = _dec_strings(buf, pos, name)
            got: tuple[int, ...] = (len(value),)
        else:
            value, pos = _dec_array(buf, pos, name, f.dtype, f.ndim)
            got = value.shape
        for want, have in zip(f.shape, got, strict=False):
            if isinstance(want, int) and have != want:
                raise CodecError(f"field {name!r}: size {have}, expected {want}")
            if isinstance(want, str) and sizes.setdefault(want, have) != have:
                raise CodecError(f"field {name!r}: size {have} inconsistent with {sizes[want]}")
        if f.one_string:
            value = value[0]  # a one-string field holds a plain str
        values[name] = value
    if pos != len(buf):
        raise CodecError(f"{len(buf) - pos} trailing bytes after {cls.__name__}")
    if kind is not None and kind.check is not None:
        try:
            kind.check(values, sizes)
        except ValueError as exc:
            raise CodecError(str(exc)) from None
    if t in (T_ARM_CMD, T_ACCEPTED) and values["kind"] not in ARM_KINDS:
        raise CodecError(f"{cls.__name__}: unknown kind {values['kind']!r}")
    return cls(stamp=stamp, **values)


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
