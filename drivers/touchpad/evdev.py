"""Sans-I/O codec of the Linux evdev stream (``struct input_event``) of one touchpad.

Wire format (64-bit Linux, ``linux/input.h``), little-endian, 24 bytes per event::

    struct timeval time;   // tv_sec int64, tv_usec int64 (kernel time of the event)
    __u16 type;            // EV_SYN, EV_KEY, EV_REL, EV_ABS, EV_MSC, ...
    __u16 code;            // SYN_REPORT, BTN_TOUCH, REL_X, ABS_X, ...
    __s32 value;

Events arrive in frames closed by ``EV_SYN/SYN_REPORT``. ``EV_SYN/SYN_DROPPED`` means the kernel
buffer overflowed: every event up to and including the next ``SYN_REPORT`` must be discarded and
the pad's absolute state taken afresh (kernel Documentation/input/event-codes.rst).

Why by hand: python-evdev decodes the same struct but only from a real ``/dev/input`` node
through its C extension and ioctls; a codec that takes bytes is what a pipe, a pty, the fuzz
tests and the benchmark need, and ``struct`` is the library for the job.

Resynchronisation: a kernel char device always returns whole events, but a pipe or a replayed
capture may carry garbage or be cut mid-event. :class:`EvdevDecoder` validates every 24-byte
window (known type, code in range, ``tv_usec`` < 1e6, key values 0..2); on an invalid window it
records a :class:`~tpc_hw.errors.ProtocolError`, skips one byte, and treats the current frame as
dropped (as after ``SYN_DROPPED``) until the next valid ``SYN_REPORT``.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field

from tpc_hw.errors import ProtocolError

EVENT = struct.Struct("<qqHHi")
EVENT_SIZE = EVENT.size  # 24

EV_SYN, EV_KEY, EV_REL, EV_ABS, EV_MSC = 0x00, 0x01, 0x02, 0x03, 0x04
EV_SW, EV_LED, EV_SND, EV_REP = 0x05, 0x11, 0x12, 0x14
EV_FF, EV_PWR, EV_FF_STATUS = 0x15, 0x16, 0x17
SYN_REPORT, SYN_CONFIG, SYN_MT_REPORT, SYN_DROPPED = 0, 1, 2, 3
REL_X, REL_Y = 0x00, 0x01
ABS_X, ABS_Y = 0x00, 0x01
ABS_MT_POSITION_X, ABS_MT_POSITION_Y = 0x35, 0x36
BTN_LEFT, BTN_TOUCH = 0x110, 0x14A
MSC_TIMESTAMP = 0x05

_CODE_MAX = {EV_SYN: 0x0F, EV_KEY: 0x2FF, EV_REL: 0x0F, EV_ABS: 0x3F, EV_MSC: 0x07, EV_SW: 0x10,
             EV_LED: 0x0F, EV_SND: 0x07, EV_REP: 0x01, EV_FF: 0x7F, EV_PWR: 0xFFFF,
             EV_FF_STATUS: 0x01}
MAX_ERRORS_KEPT = 32


@dataclass(frozen=True, slots=True)
class InputEvent:
    """One ``struct input_event``; ``t_s`` is the kernel timestamp in seconds."""

    t_s: float
    type: int
    code: int
    value: int


@dataclass(frozen=True, slots=True)
class PadReport:
    """One SYN_REPORT frame of a pad, reduced to what a touchpad needs.

    ``rel_x``/``rel_y``: summed EV_REL motion (device counts). ``abs_x``/``abs_y``: the last
    absolute position in the frame (``None`` if none). ``touch``: BTN_TOUCH (or BTN_LEFT) state
    change in the frame (``None`` if none). ``t_s``: kernel time of the SYN_REPORT, seconds.
    ``resync``: the frame follows dropped events (SYN_DROPPED or garbage): absolute baselines
    must be taken afresh.
    """

    t_s: float
    rel_x: int = 0
    rel_y: int = 0
    abs_x: int | None = None
    abs_y: int | None = None
    touch: bool | None = None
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
    if type_ == EV_SYN and code == SYN_REPORT and value != 0:
        return f"SYN_REPORT with value {value}"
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


@dataclass
class EvdevDecoder:
    """Streaming decoder: bytes in (any chunking), :class:`PadReport` frames out.

    Never raises on bad input: each problem is counted in ``n_errors`` and kept (the last
    :data:`MAX_ERRORS_KEPT`) in ``errors`` as a ProtocolError, and decoding resumes.
    """

    errors: deque[ProtocolError] = field(default_factory=lambda: deque(maxlen=MAX_ERRORS_KEPT))
    n_errors: int = 0
    n_events: int = 0
    n_dropped_frames: int = 0
    _buf: bytearray = field(default_factory=bytearray)
    _dropping: bool = False
    _resync_pending: bool = True
    _rel_x: int = 0
    _rel_y: int = 0
    _abs_x: int | None = None
    _abs_y: int | None = None
    _touch: bool | None = None
    _in_garbage: bool = False

    def feed(self, data: bytes) -> list[PadReport]:
        """Decode what is complete in ``data`` (plus earlier leftovers); keep the remainder."""
        self._buf += data
        out: list[PadReport] = []
        buf = self._buf
        pos = 0
        end = len(buf)
        while end - pos >= EVENT_SIZE:
            if not self._in_garbage:  # fast path: whole aligned events in one unpack
                n = (end - pos) // EVENT_SIZE
                clean = True
                for sec, usec, t, c, v in EVENT.iter_unpack(bytes(buf[pos : pos + n * EVENT_SIZE])):
                    if _problem(sec, usec, t, c, v) is not None:
                        clean = False
                        break
                    pos += EVENT_SIZE
                    self.n_events += 1
                    report = self._event(sec + usec * 1e-6, t, c, v)
                    if report is not None:
                        out.append(report)
                if clean:
                    continue
            try:
                ev = decode_event(bytes(buf[pos : pos + EVENT_SIZE]))
            except ProtocolError as exc:
                if not self._in_garbage:  # one error per run of garbage, not per byte
                    self._error(exc)
                self._in_garbage = True
                self._start_dropping()
                pos += 1
                continue
            self._in_garbage = False
            pos += EVENT_SIZE
            self.n_events += 1
            report = self._event(ev.t_s, ev.type, ev.code, ev.value)
            if report is not None:
                out.append(report)
        del buf[:pos]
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
        self._clear_frame()

    def _clear_frame(self) -> None:
        self._rel_x = self._rel_y = 0
        self._abs_x = self._abs_y = None
        self._touch = None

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
                self._clear_frame()
                return None
            report = PadReport(t_s, self._rel_x, self._rel_y, self._abs_x, self._abs_y,
                               self._touch, self._resync_pending)
            self._resync_pending = False
            self._clear_frame()
            return report
        if self._dropping:
            return None
        if t == EV_REL:
            if c == REL_X:
                self._rel_x += v
            elif c == REL_Y:
                self._rel_y += v
        elif t == EV_ABS:
            if c in (ABS_X, ABS_MT_POSITION_X):
                self._abs_x = v
            elif c in (ABS_Y, ABS_MT_POSITION_Y):
                self._abs_y = v
        elif t == EV_KEY and c in (BTN_TOUCH, BTN_LEFT) and v in (0, 1):
            self._touch = bool(v)
        return None
