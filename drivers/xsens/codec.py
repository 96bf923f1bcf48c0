"""Sans-I/O Xbus frame codec: build frames, and parse a byte stream with resynchronisation.

Frame (reference ``xsens_xbus.md`` §1)::

    standard:  FA BID MID LEN(0..254)       DATA CS
    extended:  FA BID MID FF LENH LENL      DATA CS     (LEN >= 255, big-endian)

The checksum makes the sum of every byte after the preamble (BID, MID, all length bytes,
data and CS) 0 mod 256. The parser scans for ``FA``, reads the header, bounds the length
(``MAX_EXTENDED_LENGTH``), waits for the whole frame, verifies the checksum and, on any
failure, skips one byte past that ``FA`` and rescans: garbage costs bytes, never frames that
follow it. A frame with BID and MID both 0 is rejected (XDA does the same: such "frames" occur
inside GNSS raw data).

Written here because no maintained Python package speaks Xbus (the ethz driver is a ROS node
whose parser mis-checks extended frames).
"""

from __future__ import annotations

from dataclasses import dataclass

from tpc_hw.drivers.xsens.messages import (
    BID_MASTER,
    LENGTH_EXTENDER,
    MAX_EXTENDED_LENGTH,
    MAX_SHORT_LENGTH,
    PREAMBLE,
)
from tpc_hw.errors import ProtocolError


@dataclass(frozen=True, slots=True)
class XbusMessage:
    mid: int
    data: bytes
    bid: int = BID_MASTER


def build_frame(mid: int, data: bytes = b"", bid: int = BID_MASTER) -> bytes:
    """One complete Xbus frame (extended length form when ``len(data) > 254``)."""
    n = len(data)
    if n > MAX_EXTENDED_LENGTH:
        raise ProtocolError(f"payload of {n} bytes exceeds {MAX_EXTENDED_LENGTH}")
    if not (0 <= mid <= 0xFF and 0 <= bid <= 0xFF):
        raise ProtocolError(f"BID/MID out of range: {bid}, {mid}")
    if n <= MAX_SHORT_LENGTH:
        head = bytes((bid, mid, n))
    else:
        head = bytes((bid, mid, LENGTH_EXTENDER, n >> 8, n & 0xFF))
    body = head + bytes(data)
    return bytes((PREAMBLE,)) + body + bytes(((-sum(body)) & 0xFF,))


def parse_frame(frame: bytes) -> XbusMessage:
    """Parse exactly one frame; :class:`ProtocolError` says what is wrong with it."""
    b = bytes(frame)
    if len(b) < 5:
        raise ProtocolError(f"Xbus frame too short ({len(b)} bytes)")
    if b[0] != PREAMBLE:
        raise ProtocolError(f"Xbus frame does not start with 0xFA (0x{b[0]:02X})")
    if b[3] == LENGTH_EXTENDER:
        if len(b) < 7:
            raise ProtocolError("extended Xbus frame too short")
        n = (b[4] << 8) | b[5]
        start = 6
        if n > MAX_EXTENDED_LENGTH:
            raise ProtocolError(f"extended length {n} exceeds {MAX_EXTENDED_LENGTH}")
    else:
        n = b[3]
        start = 4
    if len(b) != start + n + 1:
        raise ProtocolError(f"Xbus frame length {len(b)} does not match LEN {n}")
    if sum(b[1:]) & 0xFF:
        raise ProtocolError("Xbus checksum mismatch")
    if b[1] == 0 and b[2] == 0:
        raise ProtocolError("Xbus frame with BID 0 and MID 0 (not a real message)")
    return XbusMessage(b[2], b[start : start + n], b[1])


class XbusParser:
    """Streaming parser: ``feed(bytes)`` returns the complete messages; never raises.

    Counters: ``frames`` parsed, ``skipped_bytes`` discarded while resynchronising,
    ``bad_checksums``, ``bad_lengths``. ``max_length`` bounds the payload (so the memory held
    for an incomplete frame). ``bids``: the bus identifiers to accept (``None``: any); a
    standalone MTi only sends BID 0xFF, and rejecting other BIDs at once keeps a stray ``FA``
    in garbage from holding back the frames after it until its claimed length has arrived.
    """

    def __init__(self, max_length: int = MAX_EXTENDED_LENGTH,
                 bids: frozenset[int] | None = None) -> None:
        self.max_length = max_length
        self.bids = bids
        self._buf = b""
        self.frames = 0
        self.skipped_bytes = 0
        self.bad_checksums = 0
        self.bad_lengths = 0

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        self._buf = b""

    def feed(self, data: bytes) -> list[XbusMessage]:
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        out: list[XbusMessage] = []
        pos = 0
        n_buf = len(buf)
        max_len = self.max_length
        while True:
            i = buf.find(PREAMBLE, pos)
            if i < 0:
                self.skipped_bytes += n_buf - pos
                pos = n_buf
                break
            if i > pos:
                self.skipped_bytes += i - pos
            pos = i
            if n_buf - i < 2:
                break
            if self.bids is not None and buf[i + 1] not in self.bids:
                self.skipped_bytes += 1
                pos = i + 1
                continue
            if n_buf - i < 4:
                break
            ln = buf[i + 3]
            if ln == LENGTH_EXTENDER:
                if n_buf - i < 6:
                    break
                ln = (buf[i + 4] << 8) | buf[i + 5]
                start = i + 6
                if ln > max_len or ln <= MAX_SHORT_LENGTH:
                    # too long, or an extended form that must have been short: not a frame
                    self.bad_lengths += 1
                    self.skipped_bytes += 1
                    pos = i + 1
                    continue
            else:
                start = i + 4
            end = start + ln + 1
            if end > n_buf:
                break
            if sum(buf[i + 1 : end]) & 0xFF or (buf[i + 1] == 0 and buf[i + 2] == 0):
                self.bad_checksums += 1
                self.skipped_bytes += 1
                pos = i + 1
                continue
            out.append(XbusMessage(buf[i + 2], buf[start : end - 1], buf[i + 1]))
            self.frames += 1
            pos = end
        self._buf = buf[pos:] if pos else buf
        return out
