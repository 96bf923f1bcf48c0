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

Resynchronisation (:class:`EvdevFramer`): a kernel char device returns whole events, but a
pipe or a replayed capture may carry garbage or be cut mid-event, and a misaligned 24-byte
window can pass the field checks (it once re-locked 16 bytes off, with timestamps of 6e18 s).
Every record is checked: known type, code in range, key values 0..2, ``tv_usec`` < 1e6,
``tv_sec`` < :data:`SEC_MAX` and within :data:`MAX_BACKWARD_S` before / :data:`MAX_FORWARD_S`
after the clock reference (the validated first record's, moved to a record beyond it that is
within those bounds of its predecessor), as a misaligned window's ``tv_sec`` is made of other
fields. On
the first bad record the framer stops emitting, and if bytes must be skipped, records one
:class:`~tpc_hw.errors.ProtocolError`, reports a gap (the decoder then drops the frame in
progress as after ``SYN_DROPPED``) and hunts, counting the skipped bytes in
``n_skipped_bytes``. An offset is taken (``in_sync`` again) only when its records up to a
``SYN_REPORT`` (value 0 or 1) all pass those checks with non-decreasing timestamps: one frame
when the first timestamp is plausible against the last good one (or at offset 0 of the
stream), one of two records at least when there is no good timestamp yet, and
:data:`RESYNC_FRAMES_NO_CLOCK` frames at distinct times when it is not plausible (a stepped
clock; zeroed bytes never qualify). Nothing from an alignment is emitted before that, which
delays no report: a frame is reported at its ``SYN_REPORT``. A candidate looks ahead at most
:data:`RESYNC_WINDOW` records and the hunt jumps to offsets whose ``tv_usec`` high bytes are
zero, so decoding stays linear in the input; unresolved bytes wait for the next feed.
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
MAX_BACKWARD_S = 60
"""A record may be stamped this much before the previous one (a realtime clock stepped back by
NTP); further back it is not taken as the next record."""
MAX_FORWARD_S = 7 * 86_400
"""...or this much after it (a pad left untouched for days)."""
RESYNC_WINDOW = 256
"""Records a resynchronisation candidate may look ahead (a frame of a 10-finger pad is ~60)."""
RESYNC_FRAMES_NO_CLOCK = 3
"""Whole frames, at distinct times, a candidate needs when its first timestamp is implausible
against the last good one (a stepped clock); a run of zeroed bytes, records all at t = 0,
never makes them."""
SEC_MAX = 1 << 33
"""``tv_sec`` at or beyond this (year 2242) is no kernel timestamp, realtime or monotonic."""
_USEC_HIGH = bytes(5)  # bytes 11..15 of a record: tv_usec < 1e6 < 2**20 leaves them zero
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
    if not 0 <= sec < SEC_MAX or not 0 <= usec < 1_000_000:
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


Record = tuple[int, int, int, int, int]
"""One validated ``struct input_event``: ``(tv_sec, tv_usec, type, code, value)``."""


@dataclass
class EvdevFramer:
    """Bytes in (any chunking), validated records out, resynchronising on garbage.

    :meth:`feed` returns the records in stream order, with ``None`` where bytes were lost
    (what follows is the first record of a validated alignment). Never raises on bad input:
    each stretch of skipped bytes is one error in ``n_errors`` and ``errors`` (the last
    :data:`MAX_ERRORS_KEPT`), its bytes are counted in ``n_skipped_bytes``. A fresh framer
    validates offset 0 like any other candidate, which delays nothing: a frame is only
    reported at its ``SYN_REPORT``, by which time it has been validated.
    """

    errors: deque[ProtocolError] = field(default_factory=lambda: deque(maxlen=MAX_ERRORS_KEPT))
    n_errors: int = 0
    n_records: int = 0
    n_skipped_bytes: int = 0
    locked: bool = False
    """The current alignment has been validated (records are being emitted)."""
    last_sec: int | None = None
    """``tv_sec`` of the last good record (the reference of the timestamp checks)."""
    _buf: bytes = b""
    _lo: int = 0  # bounds of tv_sec while locked
    _hi: int = 0
    _why: str | None = None  # why the last alignment was left
    _skipping: bool = False  # the current unlocked stretch has skipped bytes (one error)

    @property
    def pending_bytes(self) -> int:
        """Bytes kept for the next feed: less than one record when locked, at most
        :data:`RESYNC_WINDOW` records while a candidate alignment waits for its frame."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Record | None]:
        buf = self._buf + bytes(data)
        out: list[Record | None] = []
        pos = 0
        end = len(buf)
        code_max = _CODE_MAX.get
        while end - pos >= EVENT_SIZE:
            if self.locked:
                pos = self._run(buf, pos, end, out)
                continue
            sec, usec, t, c, _ = EVENT.unpack_from(buf, pos)  # most offsets fail here
            m = code_max(t)
            ok = m is not None and c <= m and 0 <= sec < SEC_MAX and 0 <= usec < 1_000_000
            fresh = pos == 0 and self.n_records == 0 and self.n_skipped_bytes == 0
            verdict = self._candidate(buf, pos, end, fresh) if ok else False
            if verdict is None:  # the candidate's frame is not complete yet: wait for more
                break
            if verdict:
                self.locked = True
                self._skipping = False
                self._why = None
                self.last_sec = sec  # the validated clock
                self._rebase(sec)
                continue
            if not self._skipping:  # a new stretch of lost bytes: one error, one gap
                self._skipping = True
                why = self._why or _problem(*EVENT.unpack_from(buf, pos))
                self.n_errors += 1
                self.errors.append(ProtocolError(
                    f"evdev: {why or 'no valid frame at this offset'}; resynchronising"))
                out.append(None)
            self._why = None
            # next offset whose tv_usec has its high 5 bytes zero, as every valid one has
            i = buf.find(_USEC_HIGH, pos + 12, end)
            nxt = i - 11 if i >= 0 else end - 15
            self.n_skipped_bytes += nxt - pos
            pos = nxt
        self._buf = buf[pos:]
        return out

    def _run(self, buf: bytes, pos: int, end: int, out: list[Record | None]) -> int:
        """Emit aligned records from ``pos``; on a bad one, unlock there. The next pos."""
        n = (end - pos) // EVENT_SIZE
        lo, hi = self._lo, self._hi  # around the reference: the lock's, or the last re-base
        start = pos
        code_max = _CODE_MAX.get
        append = out.append
        view = memoryview(buf)
        problem = None
        for rec in EVENT.iter_unpack(view[pos : pos + n * EVENT_SIZE]):
            sec, usec, t, c, v = rec
            m = code_max(t)  # the checks of _problem, inline: this is the hot loop
            if (m is None or c > m or not lo <= sec <= hi or not 0 <= usec < 1_000_000
                    or (t == EV_KEY and not 0 <= v <= 2)):
                problem = _problem(sec, usec, t, c, v)
                if problem is None:  # only the timestamp: judge it against the previous record
                    prev = EVENT.unpack_from(buf, pos - EVENT_SIZE)[0] if pos > start else (
                        self.last_sec)
                    if prev is not None and prev - MAX_BACKWARD_S <= sec <= prev + MAX_FORWARD_S:
                        lo, hi = self._rebase(sec)
                    else:
                        problem = f"tv_sec {sec} too far from the previous record's {prev}"
                if problem is not None:
                    break
            pos += EVENT_SIZE
            append(rec)
        view.release()
        if problem is None:
            if pos > start:
                self.n_records += (pos - start) // EVENT_SIZE
                self.last_sec = sec  # the last record of the loop
            return pos
        if pos > start:
            self.n_records += (pos - start) // EVENT_SIZE
            self.last_sec = EVENT.unpack_from(buf, pos - EVENT_SIZE)[0]
        self._why = problem
        self.locked = False
        return pos

    def _rebase(self, sec: int) -> tuple[int, int]:
        """Centre the hot loop's ``tv_sec`` bounds on ``sec``; the new bounds."""
        self._lo, self._hi = max(0, sec - MAX_BACKWARD_S), min(SEC_MAX - 1, sec + MAX_FORWARD_S)
        return self._lo, self._hi

    def _candidate(self, buf: bytes, pos: int, end: int, fresh: bool) -> bool | None:
        """Whether the records from ``pos`` validate an alignment (None: need more bytes).

        ``fresh``: ``pos`` is offset 0 of the stream, where a char device starts a record,
        so a lone ``SYN_REPORT`` may be the frame; elsewhere a frame needs two records
        unless its timestamp is plausible against the last good one."""
        last = self.last_sec
        prev: tuple[int, int] | None = None
        frame_t = (-1, 0)
        frames_needed = 1
        min_records = 1 if fresh else 2
        frames = n = 0
        p = pos
        unpack_from = EVENT.unpack_from
        code_max = _CODE_MAX.get
        while p + EVENT_SIZE <= end:
            sec, usec, t, c, v = unpack_from(buf, p)
            m = code_max(t)  # the checks of _problem, inline
            if (m is None or c > m or not 0 <= sec < SEC_MAX or not 0 <= usec < 1_000_000
                    or (t == EV_KEY and not 0 <= v <= 2)):
                return False
            if prev is None:
                if last is not None:
                    if last - MAX_BACKWARD_S <= sec <= last + MAX_FORWARD_S:
                        min_records = 1
                    else:
                        frames_needed = RESYNC_FRAMES_NO_CLOCK  # the clock stepped, or garbage
            elif (sec, usec) < prev or sec - prev[0] > MAX_FORWARD_S:
                return False
            prev = (sec, usec)
            n += 1
            p += EVENT_SIZE
            if t == EV_SYN and c == SYN_REPORT:
                if v not in (0, 1):
                    return False
                if n >= min_records and prev > frame_t:  # frames at distinct times
                    frames += 1
                    frame_t = prev
                    if frames >= frames_needed:
                        return True
            if n >= RESYNC_WINDOW:
                return False
        return None


class _Slot:
    """One multi-touch slot: its contact's tracking id (-1: none), position, and age."""

    __slots__ = ("id", "x", "y", "since")

    def __init__(self) -> None:
        self.id = -1
        self.x: int | None = None
        self.y: int | None = None
        self.since = 0


def _framer_attr(name: str, doc: str) -> property:
    """A read-only view of the decoder's framer attribute ``name``."""
    return property(lambda self: getattr(self.framer, name), doc=doc)


@dataclass
class EvdevDecoder:
    """Streaming decoder: bytes in (any chunking), :class:`PadReport` frames out.

    ``finger_slot``: -1 (default) lets the oldest contact down drive the pad; ``n`` >= 0 only
    the contact in multi-touch slot ``n``. Never raises on bad input: each problem is counted
    in ``n_errors`` and kept (the last :data:`MAX_ERRORS_KEPT`) in ``errors`` as a
    ProtocolError, and decoding resumes.
    """

    finger_slot: int = -1
    framer: EvdevFramer = field(default_factory=EvdevFramer)
    n_dropped_frames: int = 0
    _dropping: bool = False
    _resync_pending: bool = True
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
        out: list[PadReport] = []
        event = self._event
        for rec in self.framer.feed(data):
            if rec is None:  # bytes lost: the frame in progress is incomplete
                self._start_dropping()
                continue
            sec, usec, t, c, v = rec
            report = event(sec + usec * 1e-6, t, c, v)
            if report is not None:
                out.append(report)
        return out

    errors = _framer_attr("errors", "The last :data:`MAX_ERRORS_KEPT` ProtocolErrors.")
    n_errors = _framer_attr("n_errors", "Stretches of skipped bytes (garbage) found.")
    n_skipped_bytes = _framer_attr("n_skipped_bytes", "Bytes skipped while resynchronising.")
    n_events = _framer_attr("n_records", "Events decoded from validated alignments.")
    pending_bytes = _framer_attr("pending_bytes", "Bytes kept for the next feed.")

    @property
    def in_sync(self) -> bool:
        """False while events are being discarded: from garbage until an alignment validates,
        and after SYN_DROPPED or garbage until the next SYN_REPORT."""
        return self.framer.locked and not self._dropping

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
