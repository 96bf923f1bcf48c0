"""A small versioned binary codec for the samples and commands that cross a process boundary.

Why by hand: the payloads are a handful of fixed-layout numpy arrays; a schema library
(protobuf, flatbuffers, capnp) would add a code generator and a dependency for four structs,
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
from tpc_hw.samples import ImuFrame, JointState, SkinFrame, Stamp, Status, TouchFrame

MAGIC = b"TPCH"
VERSION = 1
HEADER = struct.Struct("<4sBBHqqdB3x")
MAX_ELEMENTS = 1 << 16
"""No array in any payload may hold more elements (a skin has a few thousand taxels at most)."""
MAX_STRINGS = 64
MAX_PAYLOAD = 4 << 20

T_TOUCH, T_SKIN, T_IMU, T_JOINTS, T_ARM_CMD, T_ACCEPTED, T_FAULT = 1, 2, 3, 4, 16, 17, 32

_DTYPES: dict[int, np.dtype] = {
    1: np.dtype("<f8"),
    2: np.dtype("u1"),
    3: np.dtype("<i4"),
    4: np.dtype("<i8"),
    5: np.dtype("?"),
}
_CODES = {dt: code for code, dt in _DTYPES.items()}
_STR = "str"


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

# schema: type -> list of (field, dtype or "str", ndim, fixed dims (None = any, "n" = shared))
_SCHEMA: dict[int, tuple[type, list[tuple[str, object, int, tuple]]]] = {
    T_TOUCH: (TouchFrame, [
        ("du", np.dtype("<f8"), 1, ("p",)),
        ("dv", np.dtype("<f8"), 1, ("p",)),
        ("contact", np.dtype("?"), 1, ("p",)),
        ("pads", _STR, 0, ("p",)),
    ]),
    T_SKIN: (SkinFrame, [
        ("raw", np.dtype("u1"), 1, ("n",)),
        ("pressure", np.dtype("<f8"), 1, ("n",)),
        ("taxel_ids", np.dtype("<i4"), 2, ("n", 3)),
        ("valid", np.dtype("?"), 1, ("n",)),
    ]),
    T_IMU: (ImuFrame, [
        ("quat", np.dtype("<f8"), 2, ("s", 4)),
        ("acc", np.dtype("<f8"), 2, ("s", 3)),
        ("gyro", np.dtype("<f8"), 2, ("s", 3)),
        ("counter", np.dtype("<i8"), 1, ("s",)),
        ("segments", _STR, 0, ("s",)),
    ]),
    T_JOINTS: (JointState, [
        ("q", np.dtype("<f8"), 1, ("j",)),
        ("dq", np.dtype("<f8"), 1, ("j",)),
        ("names", _STR, 0, (None,)),
    ]),
    T_ARM_CMD: (ArmCommand, [
        ("kind", _STR, 0, (1,)),
        ("values", np.dtype("<f8"), 1, ("j",)),
    ]),
    T_ACCEPTED: (AcceptedCommand, [
        ("kind", _STR, 0, (1,)),
        ("values", np.dtype("<f8"), 1, ("j",)),
        ("client", _STR, 0, (1,)),
        ("session", _STR, 0, (1,)),
    ]),
    T_FAULT: (Fault, [
        ("error", _STR, 0, (1,)),
        ("message", _STR, 0, (1,)),
    ]),
}
_TYPE_OF: dict[type, int] = {cls: t for t, (cls, _) in _SCHEMA.items()}
TYPE_NAMES = {T_TOUCH: "TouchFrame", T_SKIN: "SkinFrame", T_IMU: "ImuFrame",
              T_JOINTS: "JointState", T_ARM_CMD: "ArmCommand", T_ACCEPTED: "AcceptedCommand",
              T_FAULT: "Fault"}


def type_code(obj: object) -> int:
    try:
        return _TYPE_OF[type(obj)]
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
    _, fields = _SCHEMA[t]
    stamp: Stamp = obj.stamp  # type: ignore[attr-defined]
    t_dev = math.nan if stamp.t_device_s is None else float(stamp.t_device_s)
    out = [HEADER.pack(MAGIC, VERSION, t, len(fields), int(stamp.seq), int(stamp.t_host_ns),
                       t_dev, int(stamp.status))]
    for name, dtype, ndim, _dims in fields:
        value = getattr(obj, name)
        if dtype is _STR:
            _enc_strings(value, out)
        else:
            _enc_array(value, dtype, ndim, out)  # type: ignore[arg-type]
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


TYPE_CODES: dict[type, int] = dict(_TYPE_OF)
"""Class -> payload type code."""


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
    if t not in _SCHEMA:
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
    schema = _SCHEMA.get(t)
    if schema is None:
        raise CodecError(f"unknown payload type {t}")
    cls, fields = schema
    if nfields != len(fields):
        raise CodecError(f"{TYPE_NAMES[t]}: {nfields} fields, expected {len(fields)}")
    if status >= len(_STATUSES):
        raise CodecError(f"unknown status {status}")
    stamp = Stamp(seq, t_host_ns, None if math.isnan(t_dev) else t_dev, _STATUSES[status])
    pos = HEADER.size
    values: dict[str, object] = {}
    sizes: dict[str, int] = {}
    for name, dtype, ndim, dims in fields:
        if dtype is _STR:
            value, pos = _dec_strings(buf, pos, name)
            got: tuple[int, ...] = (len(value),)
        else:
            value, pos = _dec_array(buf, pos, name, dtype, ndim)  # type: ignore[arg-type]
            got = value.shape
        for want, have in zip(dims, got, strict=False):
            if isinstance(want, int) and have != want:
                raise CodecError(f"field {name!r}: size {have}, expected {want}")
            if isinstance(want, str) and sizes.setdefault(want, have) != have:
                raise CodecError(f"field {name!r}: size {have} inconsistent with {sizes[want]}")
        values[name] = value
    if pos != len(buf):
        raise CodecError(f"{len(buf) - pos} trailing bytes after {TYPE_NAMES[t]}")
    if t == T_JOINTS and values["names"] and len(values["names"]) != sizes["j"]:  # type: ignore[arg-type]
        raise CodecError("JointState: names do not match the joint count")
    if t in (T_ARM_CMD, T_ACCEPTED, T_FAULT):
        for k in ("kind", "error", "message", "client", "session"):
            if k in values:
                values[k] = values[k][0]  # type: ignore[index]
        if t != T_FAULT and values["kind"] not in ARM_KINDS:
            raise CodecError(f"{TYPE_NAMES[t]}: unknown kind {values['kind']!r}")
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
