"""Sans-I/O codec of the Linux evdev stream (``struct input_event``) of one touchpad.

Wire format (64-bit Linux, ``linux/input.h``), little-endian, 24 bytes per event::

    struct timeval time;   // tv_sec int64, tv_usec int64 (kernel time of the event)
    __u16 type;            // EV_SYN, EV_KEY, EV_REL, EV_ABS, EV_MSC, ...
    __u16 code;            // SYN_REPORT, BTN_TOUCH, REL_X, ABS_X, ...
    __s32 value;

Events arrive in frames closed by ``EV_SYN/SYN_REPORT``, whatever its value (the kernel sends
value 1 after releasing held keys, ``input_reset_device``). ``EV_SYN/SYN_DROPPED`` means the
kernel buffer overflowed: every event up to and including the next ``SYN_REPORT`` must be
discarded and the pad's absolute state taken afresh (kernel Documentation/input/event-codes.rst).

State, not deltas (Documentation/input/multi-touch-protocol.rst, ``input-mt.c``): the kernel
sends an absolute axis only when its value changes, so positions are kept between frames.

* Multi-touch protocol B: ``ABS_MT_SLOT`` selects a slot, ``ABS_MT_TRACKING_ID`` >= 0 puts a
  contact in it (-1 lifts it), ``ABS_MT_POSITION_X/Y`` move the contact of the current slot. Once
  a pad has sent a tracking id, one contact drives the pad: the oldest contact down (as the
  kernel's own pointer emulation picks), or only the one in ``finger_slot`` when the rig says so.
  When it lifts, the next oldest takes over with a fresh baseline, never a jump. The pad's
  ``ABS_X/ABS_Y`` (pointer emulation) are then ignored; a ``BTN_TOUCH`` 0 still means no
  contact (the kernel releases keys on a reset without touching the slots). Protocol A
  (``SYN_MT_REPORT``, no tracking ids) is read through its ``ABS_X/ABS_Y`` pointer emulation.
* Single-touch pads: ``ABS_X/ABS_Y`` with ``BTN_TOUCH`` as the contact.
* ``BTN_LEFT``/``BTN_RIGHT``/... are buttons (:attr:`PadReport.buttons`); a click never changes
  the contact. ``BTN_TOOL_*`` (finger counts) are ignored.

Motion (:attr:`PadReport.abs_dx`) is counted only between two frames in which the same contact
is down (any change of position on a pad that reports no contact at all), so a touch-down, a
change of finger or a resynchronisation is a new baseline.

Why by hand: python-evdev decodes the same struct but only from a real ``/dev/input`` node
through its C extension and ioctls; a codec that takes bytes is what a pipe, a pty, the fuzz
tests and the benchmark need, and ``struct`` is the library for the job.

Resynchronisation: a kernel char device always returns whole events, but a pipe or a replayed
capture may carry garbage or be cut mid-event. :class:`EvdevDecoder` validates every 24-byte
window (known type, code in range, ``tv_usec`` < 1e6, key values 0..2); on an invalid window it
records a :class:`~tpc_hw.errors.ProtocolError`, skips one byte, and treats the current frame as
dropped (as after ``SYN_DROPPED``) until the next valid ``SYN_REPORT``. Each byte is looked at a
bounded number of times, so decoding is linear in the input.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

from tpc_hw.errors import ProtocolError

EVENT = struct.Struct("<qqHHi")
EVENT_SIZE = EVENT.size  # 24

EV_SYN, EV_KEY, EV_REL, EV_ABS, EV_MSC = 0x00, 0x01, 0x02, 0x03, 0x04
EV_SW, EV_LED, EV_SND, EV_REP = 0x05, 0x11, 0x12, 0x14
EV_FF, EV_PWR, EV_FF_STATUS = 0x15, 0x16, 0x17
SYN_REPORT, SYN_CONFIG, SYN_MT_REPORT, SYN_DROPPED = 0, 1, 2, 3
REL_X, REL_Y = 0x00, 0x01
ABS_X, ABS_Y = 0x00, 0x01
ABS_MT_SLOT = 0x2F
ABS_MT_POSITION_X, ABS_MT_POSITION_Y = 0x35, 0x36
ABS_MT_TRACKING_ID = 0x39
BTN_MOUSE, BTN_LEFT, BTN_RIGHT, BTN_MIDDLE = 0x110, 0x110, 0x111, 0x112
BTN_TOOL_FINGER, BTN_TOUCH, BTN_TOOL_DOUBLETAP = 0x145, 0x14A, 0x14D
MSC_TIMESTAMP = 0x05
_BUTTONS = range(BTN_MOUSE, BTN_MOUSE + 8)  # BTN_LEFT .. BTN_TASK

_CODE_MAX = {EV_SYN: 0x0F, EV_KEY: 0x2FF, EV_REL: 0x0F, EV_ABS: 0x3F, EV_MSC: 0x07, EV_SW: 0x10,
             EV_LED: 0x0F, EV_SND: 0x07, EV_REP: 0x01, EV_FF: 0x7F, EV_PWR: 0xFFFF,
             EV_FF_STATUS: 0x01}
MAX_ERRORS_KEPT = 32
MAX_SLOTS = 64
"""Slots beyond this are ignored (touchpads have 2-10)."""


@dataclass(frozen=True, slots=True)
class InputEvent:
    """One ``struct input_event``; ``t_s`` is the kernel timestamp in seconds."""

    t_s: float
    type: int
    code: int
    value: int


class PadReport(NamedTuple):
    """One SYN_REPORT frame of a pad, reduced to what a touchpad needs (device counts).

    ``rel_x``/``rel_y``: summed EV_REL motion in the frame. ``abs_dx``/``abs_dy``: motion of the
    driving contact since the previous frame (0 at touch-down, change of finger, resync).
    ``abs_x``/``abs_y``: its position after the frame (``None`` if unknown). ``contact``: a
    contact is down after the frame (``None`` while the pad has never reported contact, neither
    BTN_TOUCH nor a tracking id). ``finger``: tracking id of the driving contact (``None`` when
    none or single-touch). ``fingers``: contacts down (multi-touch pads). ``buttons``: codes of
    the buttons held after the frame. ``t_s``: kernel time of the SYN_REPORT, seconds.
    ``resync``: the frame follows dropped events (SYN_DROPPED or garbage). A named tuple: one
    is made per frame, and that is a measurable share of the decoding time.
    """

    t_s: float
    rel_x: int = 0
    rel_y: int = 0
    abs_dx: int = 0
    abs_dy: int = 0
    abs_x: int | None = None
    abs_y: int | None = None
    contact: bool | None = None
    finger: int | None = None
    fingers: int = 0
    buttons: frozenset[int] = frozenset()
    resync: bool = False


def encode_event(t_s: float, type_: int, code: int, value: int) -> bytes:
    """Pack one event (for emulators and tests)."""
    sec = int(t_s // 1)
    usec = min(999_999, max(0, round((t_s - sec) * 1e6)))
    return EVENT.pack(sec, usec, type_, code, value)


def _problem(sec: int, usec: int, type_: int, code: int, value: int) -> str | None:
    """Why these fields cannot be an event, or None if they can."""
    if sec < 0 or not 0 <= usec < 1_000_000:
        return f"invalid timeval ({sec} s, {usec} us)"
    code_max = _CODE_MAX.get(type_)
    if code_max is None:
        return f"unknown event type 0x{type_:02x}"
    if code > code_max:
        return f"code 0x{code:x} out of range for type 0x{type_:02x}"
    if type_ == EV_KEY and value not in (0, 1, 2):
        return f"key value {value} not in 0..2"
    return None


def decode_event(data: bytes) -> InputEvent:
    """Unpack and validate exactly one 24-byte event; ProtocolError if it cannot be one."""
    if len(data) != EVENT_SIZE:
        raise ProtocolError(f"evdev: an event is {EVENT_SIZE} bytes, got {len(data)}")
    sec, usec, type_, code, value = EVENT.unpack(data)
    problem = _problem(sec, usec, type_, code, value)
    if problem is not None:
        raise ProtocolError(f"evdev: {problem}")
    return InputEvent(sec + usec * 1e-6, type_, code, value)


class _Slot:
    """One multi-touch slot: its contact's tracking id (-1: none), position, and age."""

    __slots__ = ("id", "x", "y", "since")

    def __init__(self) -> None:
        self.id = -1
        self.x: int | None = None
        self.y: int | None = None
        self.since = 0


@dataclass
class EvdevDecoder:
    """Streaming decoder: bytes in (any chunking), :class:`PadReport` frames out.

    ``finger_slot``: -1 (default) lets the oldest contact down drive the pad; ``n`` >= 0 only
    the contact in multi-touch slot ``n``. Never raises on bad input: each problem is counted
    in ``n_errors`` and kept (the last :data:`MAX_ERRORS_KEPT`) in ``errors`` as a
    ProtocolError, and decoding resumes.
    """

    finger_slot: int = -1
    errors: deque[ProtocolError] = field(default_factory=lambda: deque(maxlen=MAX_ERRORS_KEPT))
    n_errors: int = 0
    n_events: int = 0
    n_dropped_frames: int = 0
    _buf: bytes = b""
    _dropping: bool = False
    _resync_pending: bool = True
    _in_garbage: bool = False
    # frame accumulators
    _rel_x: int = 0
    _rel_y: int = 0
    # device state, kept across frames (the kernel only sends changes)
    _x: int | None = None
    _y: int | None = None
    _touch: bool | None = None
    _buttons: frozenset[int] = frozenset()
    _slots: dict[int, _Slot] = field(default_factory=dict)
    _slot: int = 0
    _mt: bool = False
    _ages: int = 0
    # what the previous frame reported
    _prev_key: object = None
    _prev_x: int | None = None
    _prev_y: int | None = None

    def feed(self, data: bytes) -> list[PadReport]:
        """Decode what is complete in ``data`` (plus earlier leftovers); keep the remainder."""
        buf = self._buf + bytes(data)
        out: list[PadReport] = []
        pos = 0
        end = len(buf)
        view = memoryview(buf)
        while end - pos >= EVENT_SIZE:
            if not self._in_garbage:  # fast path: whole aligned events in one unpack
                n = (end - pos) // EVENT_SIZE
                problem = None
                code_max = _CODE_MAX.get
                for sec, usec, t, c, v in EVENT.iter_unpack(view[pos : pos + n * EVENT_SIZE]):
                    m = code_max(t)  # the checks of _problem, inline: this is the hot loop
                    if (m is None or c > m or sec < 0 or not 0 <= usec < 1_000_000
                            or (t == EV_KEY and not 0 <= v <= 2)):
                        problem = _problem(sec, usec, t, c, v) or "invalid event"
                        break
                    pos += EVENT_SIZE
                    self.n_events += 1
                    report = self._event(sec + usec * 1e-6, t, c, v)
                    if report is not None:
                        out.append(report)
                if problem is None:
                    continue
                self._error(ProtocolError(f"evdev: {problem}"))  # one per run of garbage
                self._in_garbage = True
                self._start_dropping()
                pos += 1
                continue
            sec, usec, t, c, v = EVENT.unpack_from(buf, pos)
            if _problem(sec, usec, t, c, v) is not None:
                pos += 1
                continue
            self._in_garbage = False
            pos += EVENT_SIZE
            self.n_events += 1
            report = self._event(sec + usec * 1e-6, t, c, v)
            if report is not None:
                out.append(report)
        view.release()
        self._buf = buf[pos:]
        return out

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)

    @property
    def in_sync(self) -> bool:
        """False while events are being discarded (after garbage or SYN_DROPPED, until the
        next SYN_REPORT)."""
        return not (self._dropping or self._in_garbage)

    def _error(self, exc: ProtocolError) -> None:
        self.n_errors += 1
        self.errors.append(exc)

    def _start_dropping(self) -> None:
        if not self._dropping:
            self.n_dropped_frames += 1
        self._dropping = True
        self._rel_x = self._rel_y = 0

    def _event(self, t_s: float, t: int, c: int, v: int) -> PadReport | None:
        if t == EV_SYN:
            if c == SYN_DROPPED:
                self._start_dropping()
                return None
            if c != SYN_REPORT:
                return None
            if self._dropping:  # the SYN_REPORT that ends a dropped stretch is dropped too
                self._dropping = False
                self._resync_pending = True
                self._rel_x = self._rel_y = 0
                # what was lost is unknown: positions are new baselines when next sent
                self._x = self._y = None
                for s in self._slots.values():
                    s.x = s.y = None
                return None
            return self._report(t_s)
        if self._dropping:
            return None
        if t == EV_REL:
            if c == REL_X:
                self._rel_x += v
            elif c == REL_Y:
                self._rel_y += v
        elif t == EV_ABS:
            if c == ABS_X:
                self._x = v
            elif c == ABS_Y:
                self._y = v
            elif c == ABS_MT_SLOT:
                self._slot = v
            elif c in (ABS_MT_TRACKING_ID, ABS_MT_POSITION_X, ABS_MT_POSITION_Y):
                if not 0 <= self._slot < MAX_SLOTS:
                    return None
                slot = self._slots.get(self._slot)
                if slot is None:
                    slot = self._slots[self._slot] = _Slot()
                if c == ABS_MT_TRACKING_ID:
                    self._mt = True
                    if v >= 0 and v != slot.id:
                        self._ages += 1
                        slot.since = self._ages
                    slot.id = v if v >= 0 else -1
                elif c == ABS_MT_POSITION_X:
                    slot.x = v
                else:
                    slot.y = v
        elif t == EV_KEY and v in (0, 1):  # 2 is autorepeat
            if c == BTN_TOUCH:
                self._touch = bool(v)
            elif c in _BUTTONS:
                self._buttons = self._buttons | {c} if v else self._buttons - {c}
        return None

    def _driver(self) -> tuple[int, _Slot] | None:
        """The slot whose contact drives the pad now (multi-touch pads)."""
        if self.finger_slot >= 0:
            s = self._slots.get(self.finger_slot)
            return (self.finger_slot, s) if s is not None and s.id >= 0 else None
        down = [(s.since, n, s) for n, s in self._slots.items() if s.id >= 0]
        if not down:
            return None
        _, n, s = min(down, key=lambda d: (d[0], d[1]))
        return n, s

    def _report(self, t_s: float) -> PadReport:
        fingers = 0
        finger: int | None = None
        if self._mt:
            fingers = sum(1 for s in self._slots.values() if s.id >= 0)
            drv = self._driver()
            # BTN_TOUCH 0 with a slot still in use: the keys were reset (input_reset_device)
            contact: bool | None = drv is not None and self._touch is not False
            if drv is not None and contact:
                n, s = drv
                key: object = (n, s.id, s.since)
                x, y, finger = s.x, s.y, s.id
            else:
                key, x, y = None, None, None
        else:
            contact = self._touch
            key = None if contact is False else "single"
            x, y = self._x, self._y
        dx = dy = 0
        if key is not None and key == self._prev_key and not self._resync_pending:
            if x is not None and self._prev_x is not None:
                dx = x - self._prev_x
            if y is not None and self._prev_y is not None:
                dy = y - self._prev_y
        self._prev_key, self._prev_x, self._prev_y = key, x, y
        report = PadReport(t_s, self._rel_x, self._rel_y, dx, dy, x, y, contact, finger,
                           fingers, self._buttons, self._resync_pending)
        self._resync_pending = False
        self._rel_x = self._rel_y = 0
        return report
