"""Sans-I/O decoder of ROBOSKIN periodic skin frames: CAN frames in, triangle updates out.

Wire format (reference ``roboskin_can.md`` §1-2): standard 11-bit IDs
``CLS[10:8] | SRC[7:4] | TRIANGLE[3:0]``, class 4 (``PERIODIC_SKIN``; class 3 on legacy-config
MTB boards). Each triangle of 12 taxels sends two 8-byte frames with the same ID:

* head: ``data[0] = 0x40``, ``data[1..7]`` = taxels P0..P6;
* tail: ``data[0] = 0xC0``, ``data[1..5]`` = P7..P11, and when DLC is 8 the diagnostics
  ``code = data[6] << 8 | data[7]``: bit ``4 + i`` = taxel i out of range, low nibble =
  error (0 ok, 1 I2C no-ack, 2 triangle not connected).

The half is recognised by bit 7 of ``data[0]`` (as the old ``skinprototype`` host did), which
also accepts firmware variants of the marker byte. Halves are paired per (board, triangle) in
either order; a half older than ``max_pair_gap_s`` is discarded (its partner was lost), a half
identical to the one just completed and arriving within that gap is a duplicate and dropped.
Frames of other classes (inertial, bootloader, debug, TX overflow) and of boards or triangles
that are not configured are counted and ignored. A skin-class frame that cannot be a skin frame
(extended ID, remote frame, too short) raises :class:`~tpc_hw.errors.ProtocolError`.

No CAN library does this (python-can moves frames, it knows nothing of ROBOSKIN payloads), so the
decoder is written here, from the protocol reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tpc_hw.errors import ProtocolError

CLASS_POLLING_ANALOGSENSOR = 0x2
CLASS_PERIODIC_ANALOGSENSOR = 0x3
CLASS_PERIODIC_SKIN = 0x4
HEAD_MARKER = 0x40
TAIL_MARKER = 0xC0
TAXELS_PER_TRIANGLE = 12
TRIANGLES_PER_BOARD = 16
HEAD_TAXELS = 7
TAIL_TAXELS = 5
ERROR_OK = 0
ERROR_NOACK = 1
ERROR_NOTCONNECTED = 2
ERROR_NAMES = {0: "ok", 1: "I2C no-ack", 2: "triangle not connected"}


def skin_id(board: int, triangle: int, cls: int = CLASS_PERIODIC_SKIN) -> int:
    """The 11-bit CAN ID of a triangle's skin frames."""
    return ((cls & 0x7) << 8) | ((board & 0xF) << 4) | (triangle & 0xF)


@dataclass(frozen=True, slots=True)
class TriangleUpdate:
    """One complete triangle: 12 taxel bytes (wire convention, lower = more pressure).

    ``out_of_range``: 12-bit mask, bit i = taxel i out of range (``None`` if the tail carried no
    diagnostics). ``error``: the tail's error nibble (0 ok, 1 no-ack, 2 not connected).
    ``t``: the caller's timestamp of the later half (seconds or ns, whatever was fed).
    """

    board: int
    triangle: int
    values: bytes
    out_of_range: int | None
    error: int
    t: float

    @property
    def connected(self) -> bool:
        return self.error == ERROR_OK


@dataclass
class DecoderStats:
    frames: int = 0
    updates: int = 0
    ignored: int = 0
    duplicates: int = 0
    lost_halves: int = 0
    protocol_errors: int = 0


class SkinDecoder:
    """Pairs head and tail halves into :class:`TriangleUpdate` objects.

    ``boards``: mapping board address -> iterable of triangle numbers to accept (``None`` =
    every board, every triangle). ``classes``: the CAN classes carrying skin data (4, and 3 for
    legacy-config MTBs). ``max_pair_gap``: in the units of the timestamps fed (default seconds).
    """

    def __init__(
        self,
        boards: dict[int, Any] | None = None,
        *,
        classes: tuple[int, ...] = (CLASS_PERIODIC_SKIN,),
        max_pair_gap: float = 0.02,
    ) -> None:
        self._accept: set[int] | None = None
        if boards is not None:
            self._accept = {
                skin_id(b, t, c) for c in classes for b, tris in boards.items() for t in tris
            }
        self._classes = frozenset(classes)
        self.max_pair_gap = max_pair_gap
        # arbitration id -> [head bytes, head t, tail bytes, tail t, last head, last tail, t done]
        self._pending: dict[int, list[Any]] = {}
        self.stats = DecoderStats()

    def reset(self) -> None:
        self._pending.clear()

    def feed_message(self, msg: Any, t: float | None = None) -> TriangleUpdate | None:
        """Feed a python-can ``Message`` (``t`` defaults to ``msg.timestamp``)."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            cls = (msg.arbitration_id >> 8) & 0x7
            if cls in self._classes and not msg.is_error_frame:
                self.stats.frames += 1
                self.stats.protocol_errors += 1
                kind = "extended-ID" if msg.is_extended_id else "remote"
                raise ProtocolError(f"{kind} frame 0x{msg.arbitration_id:X} in a skin class")
            self.stats.frames += 1
            self.stats.ignored += 1
            return None
        data = bytes(msg.data[: msg.dlc])
        return self.feed(msg.arbitration_id, data, msg.timestamp if t is None else t)

    def feed(self, arbitration_id: int, data: bytes, t: float = 0.0) -> TriangleUpdate | None:
        """Feed one standard-ID data frame; returns an update when a triangle is complete."""
        stats = self.stats
        stats.frames += 1
        if arbitration_id > 0x7FF or arbitration_id < 0:
            stats.protocol_errors += 1
            raise ProtocolError(f"CAN ID 0x{arbitration_id:X} is not an 11-bit standard ID")
        if ((arbitration_id >> 8) & 0x7) not in self._classes:
            stats.ignored += 1
            return None
        accept = self._accept
        if accept is not None and arbitration_id not in accept:
            stats.ignored += 1
            return None
        n = len(data)
        if n < 1:
            stats.protocol_errors += 1
            raise ProtocolError(f"skin frame 0x{arbitration_id:03X} with no data")
        tail = data[0] & 0x80
        if (tail and n < 1 + TAIL_TAXELS) or (not tail and n < 1 + HEAD_TAXELS) or n > 8:
            stats.protocol_errors += 1
            half = "tail" if tail else "head"
            raise ProtocolError(f"skin {half} frame 0x{arbitration_id:03X} has {n} data bytes")
        slot = self._pending.get(arbitration_id)
        if slot is None:
            slot = self._pending[arbitration_id] = [None, 0.0, None, 0.0, None, None, None]
        gap = self.max_pair_gap
        i = 2 if tail else 0
        # a half equal to the one just completed, within the gap: the bus duplicated it
        done_t = slot[6]
        if done_t is not None and t - done_t <= gap and slot[4 + (i >> 1)] == data:
            stats.duplicates += 1
            return None
        if slot[i] is not None:
            stats.lost_halves += 1  # a second half of the same kind: the first's partner was lost
        slot[i] = data
        slot[i + 1] = t
        j = 2 - i
        other = slot[j]
        if other is None:
            return None
        if t - slot[j + 1] > gap:
            stats.lost_halves += 1
            slot[j] = None
            return None
        head, tail_data = (data, other) if i == 0 else (other, data)
        slot[0] = slot[2] = None
        slot[4] = head
        slot[5] = tail_data
        slot[6] = t
        if len(tail_data) == 8:
            code = (tail_data[6] << 8) | tail_data[7]
            oor: int | None = code >> 4
            err = code & 0xF
        else:
            oor, err = None, ERROR_OK
        stats.updates += 1
        return TriangleUpdate(
            (arbitration_id >> 4) & 0xF,
            arbitration_id & 0xF,
            head[1:8] + tail_data[1:6],
            oor,
            err,
            t,
        )
