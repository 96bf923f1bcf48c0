"""MTData2 (MID 0x36) payload decoder and SetOutputConfiguration payloads.

An MTData2 payload is a sequence of packets ``DataId(2, BE) | Size(1) | Content[Size]``
(reference ``xsens_xbus.md`` §3). Dispatch is on ``id & 0xFFF0``; ``id & 0x3`` is the
precision of real values (float32, fixed 12.20, fixed 16.32, float64) and ``id & 0xC`` the
coordinate system (ENU, NED, NWU). Unknown packets are skipped by their size and listed in
``unknown``. Units: quaternion wxyz (q_LS: sensor -> local frame), acceleration m/s^2 (sensor
frame), rate of turn rad/s (sensor frame), Euler angles degrees, SampleTimeFine 10 kHz ticks.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from tpc_hw.drivers.xsens.messages import (
    FREQ_MAX,
    SUBFORMAT_DOUBLE,
    SUBFORMAT_FLOAT,
    SUBFORMAT_FP1220,
    SUBFORMAT_FP1632,
    XDI_ACCELERATION,
    XDI_COORDSYS_MASK,
    XDI_DELTA_Q,
    XDI_EULER_ANGLES,
    XDI_FREE_ACCELERATION,
    XDI_MAGNETIC_FIELD,
    XDI_NONE,
    XDI_PACKET_COUNTER,
    XDI_QUATERNION,
    XDI_RATE_OF_TURN,
    XDI_ROTATION_MATRIX,
    XDI_SAMPLE_TIME_COARSE,
    XDI_SAMPLE_TIME_FINE,
    XDI_STATUS_BYTE,
    XDI_STATUS_WORD,
    XDI_SUBFORMAT_MASK,
    XDI_TEMPERATURE,
    XDI_TYPE_MASK,
    XDI_UTC_TIME,
)
from tpc_hw.errors import ProtocolError

_HDR = struct.Struct(">HB")
_U8 = struct.Struct(">B")
_U16 = struct.Struct(">H")
_U32 = struct.Struct(">I")
_UTC = struct.Struct(">IHBBBBBB")
_TWO32 = 4294967296.0
_TWO20 = 1048576.0


@dataclass
class MtData2:
    """Decoded MTData2 content; fields absent from the message are ``None``.

    (No ``slots``: the decoder creates instances without ``__init__`` and sets only the fields
    present; the class defaults answer for the others, which saves a third per message.)"""

    packet_counter: int | None = None
    sample_time_fine: int | None = None
    sample_time_coarse: int | None = None
    utc: tuple[int, ...] | None = None
    quaternion: tuple[float, ...] | None = None
    rotation_matrix: tuple[float, ...] | None = None
    """9 values, column-major as on the wire."""
    euler_deg: tuple[float, ...] | None = None
    acceleration: tuple[float, ...] | None = None
    free_acceleration: tuple[float, ...] | None = None
    rate_of_turn: tuple[float, ...] | None = None
    delta_q: tuple[float, ...] | None = None
    magnetic_field: tuple[float, ...] | None = None
    temperature: float | None = None
    status_byte: int | None = None
    status_word: int | None = None
    orientation_frame: int = 0
    """Coordinate-system bits (``id & 0xC``) of the orientation packet: 0 ENU, 4 NED, 8 NWU."""
    unknown: tuple[int, ...] = ()


_REALS: dict[int, tuple[str, int]] = {
    XDI_QUATERNION: ("quaternion", 4),
    XDI_ROTATION_MATRIX: ("rotation_matrix", 9),
    XDI_EULER_ANGLES: ("euler_deg", 3),
    XDI_ACCELERATION: ("acceleration", 3),
    XDI_FREE_ACCELERATION: ("free_acceleration", 3),
    XDI_RATE_OF_TURN: ("rate_of_turn", 3),
    XDI_DELTA_Q: ("delta_q", 4),
    XDI_MAGNETIC_FIELD: ("magnetic_field", 3),
    XDI_TEMPERATURE: ("temperature", 1),
}
_INTS: dict[int, tuple[str, struct.Struct]] = {
    XDI_PACKET_COUNTER: ("packet_counter", _U16),
    XDI_SAMPLE_TIME_FINE: ("sample_time_fine", _U32),
    XDI_SAMPLE_TIME_COARSE: ("sample_time_coarse", _U32),
    XDI_STATUS_BYTE: ("status_byte", _U8),
    XDI_STATUS_WORD: ("status_word", _U32),
}
_ORIENTATION = (XDI_QUATERNION, XDI_ROTATION_MATRIX, XDI_EULER_ANGLES)
_KIND_RAW, _KIND_F1220, _KIND_F1632, _KIND_SCALAR, _KIND_UTC, _KIND_UNKNOWN = range(6)
_new = object.__new__
_handlers: dict[int, tuple[int, str, struct.Struct | None, int, bool]] = {}
"""Full data id -> (kind, field name, struct, content size, is orientation); filled lazily."""


def _handler(did: int) -> tuple[int, str, struct.Struct | None, int, bool]:
    typ = did & XDI_TYPE_MASK
    real = _REALS.get(typ)
    if real is not None:
        name, count = real
        fmt = did & XDI_SUBFORMAT_MASK
        code = {SUBFORMAT_FLOAT: "f", SUBFORMAT_FP1220: "i", SUBFORMAT_DOUBLE: "d",
                SUBFORMAT_FP1632: "Ih"}[fmt]
        st = struct.Struct(">" + code * count)
        kind = {SUBFORMAT_FP1220: _KIND_F1220, SUBFORMAT_FP1632: _KIND_F1632}.get(fmt, _KIND_RAW)
        if count == 1 and kind == _KIND_RAW:
            kind = _KIND_SCALAR
        h = (kind, name, st, st.size, typ in _ORIENTATION)
    elif typ in _INTS:
        name, st = _INTS[typ]
        h = (_KIND_SCALAR, name, st, st.size, False)
    elif typ == XDI_UTC_TIME:
        h = (_KIND_UTC, "utc", _UTC, _UTC.size, False)
    else:
        h = (_KIND_UNKNOWN, "", None, -1, False)
    _handlers[did] = h
    return h


def decode_mtdata2(payload: bytes) -> MtData2:
    """Decode one MTData2 payload; :class:`ProtocolError` if a packet is truncated or has a
    size that does not match its type."""
    out = _new(MtData2)
    n = len(payload)
    pos = 0
    unknown: list[int] | None = None
    hdr = _HDR.unpack_from
    handlers = _handlers
    while pos < n:
        if pos + 3 > n:
            raise ProtocolError(f"MTData2: truncated packet header at byte {pos}")
        did, size = hdr(payload, pos)
        pos += 3
        end = pos + size
        if end > n:
            raise ProtocolError(f"MTData2: packet 0x{did:04X} needs {size} bytes, {n - pos} left")
        h = handlers.get(did) or _handler(did)
        kind, name, st, want, orient = h
        if kind == _KIND_UNKNOWN:
            if unknown is None:
                unknown = []
            unknown.append(did)
            pos = end
            continue
        if size != want:
            raise ProtocolError(f"MTData2: packet 0x{did:04X} has size {size}, expected {want}")
        vals = st.unpack_from(payload, pos)  # type: ignore[union-attr]
        if kind in (_KIND_RAW, _KIND_UTC):
            setattr(out, name, vals)
        elif kind == _KIND_SCALAR:
            setattr(out, name, vals[0])
        elif kind == _KIND_F1220:
            v = tuple(x / _TWO20 for x in vals)
            setattr(out, name, v[0] if len(v) == 1 else v)
        else:
            v = tuple((vals[i + 1] * _TWO32 + vals[i]) / _TWO32 for i in range(0, len(vals), 2))
            setattr(out, name, v[0] if len(v) == 1 else v)
        if orient:
            out.orientation_frame = did & XDI_COORDSYS_MASK
        pos = end
    if unknown:
        out.unknown = tuple(unknown)
    return out


def encode_packet(did: int, content: bytes) -> bytes:
    """One MTData2 packet (for tests and tools)."""
    if len(content) > 255:
        raise ProtocolError("MTData2 packet content longer than 255 bytes")
    return _HDR.pack(did, len(content)) + content


OutputConfig = tuple[tuple[int, int], ...]
"""SetOutputConfiguration entries: (data identifier, frequency Hz or 0xFFFF)."""


def default_output_config(rate_hz: int) -> OutputConfig:
    """PacketCounter, SampleTimeFine, quaternion, acceleration, rate of turn (float32, ENU) at
    ``rate_hz`` and the status word with every packet."""
    return (
        (XDI_PACKET_COUNTER, FREQ_MAX),
        (XDI_SAMPLE_TIME_FINE, FREQ_MAX),
        (XDI_QUATERNION, rate_hz),
        (XDI_ACCELERATION, rate_hz),
        (XDI_RATE_OF_TURN, rate_hz),
        (XDI_STATUS_WORD, FREQ_MAX),
    )


def encode_output_config(entries: OutputConfig) -> bytes:
    """SetOutputConfiguration payload; an empty list is sent as ``(XDI_None, 0)``."""
    if len(entries) > 32:
        raise ValueError("at most 32 output configuration entries")
    if not entries:
        entries = ((XDI_NONE, 0),)
    return b"".join(struct.pack(">HH", d, f) for d, f in entries)


def decode_output_config(payload: bytes) -> OutputConfig:
    if len(payload) % 4:
        raise ProtocolError(f"output configuration of {len(payload)} bytes (not a multiple of 4)")
    return tuple(struct.unpack_from(">HH", payload, i) for i in range(0, len(payload), 4))
