"""A small versioned binary codec for the samples and commands that cross a process boundary.

Why by hand: the payloads are a handful of fixed-layout numpy arrays; a schema library
(protobuf, flatbuffers, capnp) would add a code generator and a dependency for four structs,
and pickle is ruled out (it executes code from the wire). Every payload is::

    header  <4s B B H q q d B 3x>   magic b"TPCH", version, type, field count,
                                    seq, t_host_ns, t_device_s (NaN = none), status
    fields  per type, in a fixed order, each either
            array   <B B> dtype code, ndim, then ndim x <I> dims, then the raw little-endian data
            strings <H> count, then per string <H> length + UTF-8 bytes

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

T_TOUCH, T_SKIN, T_IMU, T_JOINTS, T_ARM_CMD, T_FAULT = 1, 2, 3, 4, 16, 32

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
    T_FAULT: (Fault, [
        ("error", _STR, 0, (1,)),
        ("message", _STR, 0, (1,)),
    ]),
}
_TYPE_OF: dict[type, int] = {cls: t for t, (cls, _) in _SCHEMA.items()}
TYPE_NAMES = {T_TOUCH: "TouchFrame", T_SKIN: "SkinFrame", T_IMU: "ImuFrame",
              T_JOINTS: "JointState", T_ARM_CMD: "ArmCommand", T_FAULT: "Fault"}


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


def _enc_strings(value: object, out: list[bytes]) -> None:
    items = (value,) if isinstance(value, str) else tuple(value)  # type: ignore[arg-type]
    out.append(struct.pack("<H", len(items)))
    for s in items:
        b = str(s).encode()
        out.append(struct.pack("<H", len(b)))
        out.append(b)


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
class _Reader:
    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes) -> None:
        self.buf = buf
        self.pos = HEADER.size

    def take(self, n: int, what: str) -> memoryview:
        end = self.pos + n
        if n < 0 or end > len(self.buf):
            left = len(self.buf) - self.pos
            raise CodecError(f"truncated payload: {what} needs {n} bytes, {left} left")
        view = memoryview(self.buf)[self.pos:end]
        self.pos = end
        return view

    def unpack(self, fmt: str, what: str) -> tuple:
        s = struct.calcsize(fmt)
        return struct.unpack(fmt, self.take(s, what))


def _dec_array(r: _Reader, name: str, dtype: np.dtype, ndim: int) -> np.ndarray:
    code, got_ndim = r.unpack("<BB", name)
    if _DTYPES.get(code) != dtype:
        raise CodecError(f"field {name!r}: dtype code {code}, expected {_CODES[dtype]}")
    if got_ndim != ndim:
        raise CodecError(f"field {name!r}: {got_ndim}-D, expected {ndim}-D")
    dims = r.unpack(f"<{ndim}I", name)
    count = 1
    for d in dims:
        count *= d
    if count > MAX_ELEMENTS:
        raise CodecError(f"field {name!r}: {count} elements exceeds the cap {MAX_ELEMENTS}")
    data = r.take(count * dtype.itemsize, name)
    arr = np.frombuffer(data, dtype=dtype).reshape(dims).copy()
    if dtype == np.dtype("?") and arr.size and arr.view(np.uint8).max() > 1:
        raise CodecError(f"field {name!r}: boolean bytes other than 0/1")
    return arr


def _dec_strings(r: _Reader, name: str) -> tuple[str, ...]:
    (count,) = r.unpack("<H", name)
    if count > MAX_STRINGS:
        raise CodecError(f"field {name!r}: {count} strings exceeds the cap {MAX_STRINGS}")
    out = []
    for _ in range(count):
        (n,) = r.unpack("<H", name)
        try:
            out.append(bytes(r.take(n, name)).decode())
        except UnicodeDecodeError as exc:
            raise CodecError(f"field {name!r}: not UTF-8") from exc
    return tuple(out)


def decode(payload: bytes | bytearray | memoryview) -> object:
    """Parse a payload back into its sample/command; :class:`CodecError` on anything wrong."""
    buf = bytes(payload)
    if len(buf) > MAX_PAYLOAD:
        raise CodecError(f"payload of {len(buf)} bytes exceeds the cap {MAX_PAYLOAD}")
    if len(buf) < HEADER.size:
        raise CodecError(f"truncated payload: {len(buf)} bytes, header needs {HEADER.size}")
    magic, version, t, nfields, seq, t_host_ns, t_dev, status = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise CodecError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise CodecError(f"unsupported codec version {version} (this build reads {VERSION})")
    if t not in _SCHEMA:
        raise CodecError(f"unknown payload type {t}")
    cls, fields = _SCHEMA[t]
    if nfields != len(fields):
        raise CodecError(f"{TYPE_NAMES[t]}: {nfields} fields, expected {len(fields)}")
    try:
        st = Status(status)
    except ValueError:
        raise CodecError(f"unknown status {status}") from None
    stamp = Stamp(seq, t_host_ns, None if math.isnan(t_dev) else t_dev, st)
    r = _Reader(buf)
    values: dict[str, object] = {}
    sizes: dict[str, int] = {}
    for name, dtype, ndim, dims in fields:
        if dtype is _STR:
            value = _dec_strings(r, name)
            got = (len(value),)
        else:
            value = _dec_array(r, name, dtype, ndim)  # type: ignore[arg-type]
            got = value.shape
        for want, have in zip(dims, got, strict=False):
            if isinstance(want, int) and have != want:
                raise CodecError(f"field {name!r}: size {have}, expected {want}")
            if isinstance(want, str) and sizes.setdefault(want, have) != have:
                raise CodecError(f"field {name!r}: size {have} inconsistent with {sizes[want]}")
        values[name] = value
    if r.pos != len(buf):
        raise CodecError(f"{len(buf) - r.pos} trailing bytes after {TYPE_NAMES[t]}")
    if t == T_JOINTS and values["names"] and len(values["names"]) != sizes["j"]:  # type: ignore[arg-type]
        raise CodecError("JointState: names do not match the joint count")
    if t in (T_ARM_CMD, T_FAULT):
        for k in ("kind", "error", "message"):
            if k in values:
                values[k] = values[k][0]  # type: ignore[index]
        if t == T_ARM_CMD and values["kind"] not in ARM_KINDS:
            raise CodecError(f"ArmCommand: unknown kind {values['kind']!r}")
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
