"""Sans-I/O codec of the tpc-hw serial touchpad protocol (ours).

Touchpads have no standard serial protocol, so this one is **our own design**, for a small
microcontroller that reads the five Ergonomic Touchpads (T0..T4) and streams them over one
UART/USB-CDC link (115200 8N1 or faster). Every pad is reported at the board's fixed rate whether
touched or not, so silence on the link means a dead link, never an idle pad.

Frame, 16 bytes, integers little-endian::

    off size field
    0   1    0xA5        sync byte 1
    1   1    0x5A        sync byte 2
    2   1    type        0x01 = REPORT (the only type of version 1)
    3   1    seq         link frame counter, +1 per frame, wraps at 256 (gaps = lost frames)
    4   1    pad         0..4 (T0..T4)
    5   1    flags       bit 0: finger on the pad; bits 1..7 zero
    6   2    du          int16, pad counts moved along u since this pad's previous report
    8   2    dv          int16, same along v
    10  4    t_ms        uint32, board clock in milliseconds (wraps after ~49.7 days)
    14  2    crc         CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 2..13

Resynchronisation: the decoder hunts for ``A5 5A``; a frame with a bad CRC, unknown type, pad
or flag bits is a :class:`~tpc_hw.errors.ProtocolError` (counted and kept, never raised from
``feed``) and the hunt resumes one byte after that sync, so one corrupted frame costs at most
itself. CRC: :func:`binascii.crc_hqx` (stdlib) computes exactly this CRC.
"""

from __future__ import annotations

import binascii
import struct
from collections import deque
from dataclasses import dataclass, field

from tpc_hw.errors import ProtocolError

SYNC = b"\xa5\x5a"
TYPE_REPORT = 0x01
FRAME_SIZE = 16
N_PADS = 5
FLAG_CONTACT = 0x01
_BODY = struct.Struct("<BBBBhhI")  # type, seq, pad, flags, du, dv, t_ms (bytes 2..13)
_CRC = struct.Struct("<H")
MAX_ERRORS_KEPT = 32


@dataclass(frozen=True, slots=True)
class SerialPadReport:
    """One REPORT frame: ``du``/``dv`` pad counts since the pad's previous report,
    ``contact`` finger on the pad, ``t_device_s`` board clock (s, wraps), ``seq`` link counter."""

    seq: int
    pad: int
    contact: bool
    du: int
    dv: int
    t_device_s: float


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode_report(seq: int, pad: int, contact: bool, du: int, dv: int, t_ms: int) -> bytes:
    """One frame (for emulators and tests); values are clipped/wrapped to their fields."""
    du = max(-32768, min(32767, int(du)))
    dv = max(-32768, min(32767, int(dv)))
    body = _BODY.pack(TYPE_REPORT, seq & 0xFF, pad, FLAG_CONTACT if contact else 0, du, dv,
                      int(t_ms) & 0xFFFFFFFF)
    return SYNC + body + _CRC.pack(crc16(body))


def decode_frame(frame: bytes) -> SerialPadReport:
    """Validate and decode exactly one 16-byte frame; ProtocolError if it is not one."""
    if len(frame) != FRAME_SIZE:
        raise ProtocolError(f"serial pad: a frame is {FRAME_SIZE} bytes, got {len(frame)}")
    if frame[:2] != SYNC:
        raise ProtocolError("serial pad: missing sync bytes A5 5A")
    body = frame[2:14]
    (crc,) = _CRC.unpack_from(frame, 14)
    if crc16(body) != crc:
        raise ProtocolError(f"serial pad: bad CRC 0x{crc:04x} (computed 0x{crc16(body):04x})")
    type_, seq, pad, flags, du, dv, t_ms = _BODY.unpack(body)
    if type_ != TYPE_REPORT:
        raise ProtocolError(f"serial pad: unknown frame type 0x{type_:02x}")
    if pad >= N_PADS:
        raise ProtocolError(f"serial pad: pad index {pad} out of 0..{N_PADS - 1}")
    if flags & ~FLAG_CONTACT:
        raise ProtocolError(f"serial pad: reserved flag bits set (0x{flags:02x})")
    return SerialPadReport(seq, pad, bool(flags & FLAG_CONTACT), du, dv, t_ms * 1e-3)


@dataclass
class SerialPadDecoder:
    """Streaming decoder: bytes in (any chunking), :class:`SerialPadReport` out.

    ``n_errors``/``errors``: rejected frames and garbage runs; ``n_lost``: frames missing
    according to ``seq`` gaps; ``garbage_bytes``: bytes skipped while hunting for sync.
    """

    errors: deque[ProtocolError] = field(default_factory=lambda: deque(maxlen=MAX_ERRORS_KEPT))
    n_errors: int = 0
    n_frames: int = 0
    n_lost: int = 0
    garbage_bytes: int = 0
    _buf: bytearray = field(default_factory=bytearray)
    _last_seq: int | None = None

    def feed(self, data: bytes) -> list[SerialPadReport]:
        self._buf += data
        buf = self._buf
        out: list[SerialPadReport] = []
        pos = 0
        while True:
            start = buf.find(SYNC, pos)
            if start < 0:
                # keep a trailing 0xA5: it may be the first half of a sync
                keep = 1 if buf and buf[-1] == SYNC[0] else 0
                skipped = len(buf) - pos - keep
                if skipped > 0:
                    self._garbage(skipped)
                pos = len(buf) - keep
                break
            if start > pos:
                self._garbage(start - pos)
            if len(buf) - start < FRAME_SIZE:
                pos = start
                break
            try:
                report = decode_frame(bytes(buf[start : start + FRAME_SIZE]))
            except ProtocolError as exc:
                self._error(exc)
                pos = start + 1
                continue
            pos = start + FRAME_SIZE
            self._count(report.seq)
            out.append(report)
        del buf[:pos]
        return out

    def _garbage(self, n: int) -> None:
        self.garbage_bytes += n
        self._error(ProtocolError(f"serial pad: skipped {n} byte(s) of garbage"))

    def _error(self, exc: ProtocolError) -> None:
        self.n_errors += 1
        self.errors.append(exc)

    def _count(self, seq: int) -> None:
        self.n_frames += 1
        if self._last_seq is not None:
            self.n_lost += (seq - self._last_seq - 1) & 0xFF
        self._last_seq = seq
