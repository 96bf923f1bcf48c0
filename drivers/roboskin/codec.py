"""Sans-I/O decoder of ROBOSKIN periodic skin frames: CAN frames in, triangle updates out.

Wire format (reference ``roboskin_can.md`` §1-2): standard 11-bit IDs
``CLS[10:8] | SRC[7:4] | TRIANGLE[3:0]``, class 4 (``PERIODIC_SKIN``; class 3 on legacy-config
MTB boards). Each triangle of 12 taxels sends two 8-byte frames with the same ID:

* head: ``data[0] = 0x40``, ``data[1..7]`` = taxels P0..P6;
* tail: ``data[0] = 0xC0``, ``data[1..5]`` = P7..P11, and when DLC is 8 the diagnostics
  ``code = data[6] << 8 | data[7]``: bit ``4 + i`` = taxel i out of range, low nibble =
  error (0 ok, 1 I2C no-ack, 2 triangle not connected).

The marker byte must be exactly ``0x40`` or ``0xC0``, as icub-main's CanBusSkin and
embObjSkin compare it (reference §2); any other first byte is refused and counted
(``stats.bad_markers``), never split on its top bit.

Pairing is by order and arrival time, never by content (an untouched skin sends the same bytes
every cycle, and every cycle is an update). Per (board, triangle) the decoder holds at most one
pending half: the next half of the other kind arriving within ``max_pair_gap`` completes the
triangle (head first or, MTB3's LIFO TX buffer, tail first). A half that finds a pending half of
the same kind, or one older than ``max_pair_gap``, replaces it and counts one lost half, so after
a loss the decoder resynchronises on the next cycle. ``max_pair_gap`` must be shorter than the
streaming period (the driver uses half the shortest board period at most), or two cycles could
pair. A bus duplicate is the same half again: the same kind and bytes as the last half of that
kind on that ID and within ``max_duplicate_gap`` of it (a CAN retransmission follows at once; the
next cycle, even with unchanged taxels, comes a period later); it is dropped and counted.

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
    bad_markers: int = 0
    """Skin-class frames whose first byte is neither 0x40 nor 0xC0 (refused)."""


_HEAD, _TAIL = 1, 2


class SkinDecoder:
    """Pairs head and tail halves into :class:`TriangleUpdate` objects.

    ``boards``: mapping board address -> iterable of triangle numbers to accept (``None`` =
    every board, every triangle). ``classes``: the CAN classes carrying skin data (4, and 3 for
    legacy-config MTBs). ``max_pair_gap`` and ``max_duplicate_gap``: in the units of the
    timestamps fed (default seconds); the duplicate window is at most the pairing window.
    """

    def __init__(
        self,
        boards: dict[int, Any] | None = None,
        *,
        classes: tuple[int, ...] = (CLASS_PERIODIC_SKIN,),
        max_pair_gap: float = 0.02,
        max_duplicate_gap: float = 0.001,
    ) -> None:
        self._accept: set[int] | None = None
        if boards is not None:
            self._accept = {
                skin_id(b, t, c) for c in classes for b, tris in boards.items() for t in tris
            }
        self._classes = frozenset(classes)
        self.max_pair_gap = max_pair_gap
        self.max_duplicate_gap = min(max_duplicate_gap, max_pair_gap)
        # arbitration id -> [pending kind (0 none), pending bytes, pending t,
        #                    last head bytes, its t, last tail bytes, its t]
        self._slots: dict[int, list[Any]] = {}
        self.stats = DecoderStats()

    def reset(self) -> None:
        self._slots.clear()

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
        marker = data[0]
        if marker == HEAD_MARKER:
            kind = _HEAD
            if n < 1 + HEAD_TAXELS or n > 8:
                stats.protocol_errors += 1
                raise ProtocolError(f"skin head frame 0x{arbitration_id:03X} has {n} data bytes")
        elif marker == TAIL_MARKER:
            kind = _TAIL
            if n < 1 + TAIL_TAXELS or n > 8:
                stats.protocol_errors += 1
                raise ProtocolError(f"skin tail frame 0x{arbitration_id:03X} has {n} data bytes")
        else:
            stats.bad_markers += 1
            return None
        slot = self._slots.get(arbitration_id)
        if slot is None:
            slot = self._slots[arbitration_id] = [0, b"", 0.0, None, 0.0, None, 0.0]
        k = 1 + 2 * kind  # this kind's last bytes (3: head, 5: tail) and their time
        if slot[k] == data and t - slot[k + 1] <= self.max_duplicate_gap:
            stats.duplicates += 1
            return None
        slot[k] = data
        slot[k + 1] = t
        pending = slot[0]
        if pending == 0:
            slot[0], slot[1], slot[2] = kind, data, t
            return None
        if pending == kind or t - slot[2] > self.max_pair_gap:
            stats.lost_halves += 1  # the pending half's partner never came
            slot[0], slot[1], slot[2] = kind, data, t
            return None
        other = slot[1]
        slot[0] = 0
        slot[1] = b""
        head, tail_data = (data, other) if kind == _HEAD else (other, data)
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
