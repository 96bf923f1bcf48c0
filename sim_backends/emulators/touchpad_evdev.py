"""Emulator of five evdev touchpads, each on a pseudo-terminal behind a stable path.

Written from the kernel's ``linux/input.h`` and ``Documentation/input/event-codes.rst``, not from
the driver's codec (only the named event constants are shared). Each pad is a raw-mode pty;
``<directory>/T0`` .. ``T4`` are symlinks to the slave ends, so a driver configured with those
paths reads ``struct input_event`` records (24 bytes: timeval 16, type u16, code u16, value s32)
exactly as from ``/dev/input/eventN``. :meth:`unplug` closes the master ends (the reader gets
EIO/EOF, as when a USB pad is pulled) and re-creates the ptys behind the same paths.

Every tick (``rate_hz``) each pad emits one frame: an ``EV_MSC/MSC_TIMESTAMP`` (as touchpads do),
the pad's pending motion and touch changes, and ``SYN_REPORT``. Absolute pads (``abs``) report
positions (``ABS_X``/``ABS_Y``, 0..``ABS_RANGE``) with ``BTN_TOUCH``; relative pads (``rel``)
``REL_X``/``REL_Y``. Multi-touch pads (``mt``) speak as a real touchpad does
(Documentation/input/multi-touch-protocol.rst, ``input-mt.c``): protocol B for two fingers
(``ABS_MT_SLOT``, ``ABS_MT_TRACKING_ID``, ``ABS_MT_POSITION_X/Y``), then the kernel's pointer
emulation (``BTN_TOUCH``, ``BTN_TOOL_FINGER``/``DOUBLETAP``, ``ABS_X/Y`` of the oldest finger),
every absolute value sent only when it changed; ``BTN_LEFT`` is the pad's click.
When the reader does not keep up, whole frames are dropped and ``SYN_DROPPED`` is sent, never a
partial event.
"""

from __future__ import annotations

import contextlib
import os
import random
import struct
import threading
import time
import tty
from collections.abc import Sequence
from pathlib import Path

from tpc_hw.drivers.touchpad.evdev import (
    ABS_MT_POSITION_X,
    ABS_MT_POSITION_Y,
    ABS_MT_SLOT,
    ABS_MT_TRACKING_ID,
    ABS_X,
    ABS_Y,
    BTN_LEFT,
    BTN_TOOL_DOUBLETAP,
    BTN_TOOL_FINGER,
    BTN_TOUCH,
    EV_ABS,
    EV_KEY,
    EV_MSC,
    EV_REL,
    EV_SYN,
    MSC_TIMESTAMP,
    REL_X,
    REL_Y,
    SYN_DROPPED,
    SYN_REPORT,
)
from tpc_hw.sim_backends.emulators._periodic import run_periodic

ABS_RANGE = 4095
_PENDING_MAX = 2048  # bytes queued per pad before frames are dropped


def _ev(t_s: float, type_: int, code: int, value: int) -> bytes:
    sec = int(t_s)
    usec = int((t_s - sec) * 1_000_000) % 1_000_000
    return struct.pack("<qqHHi", sec, usec, type_, code, value)


def noisy_mt_stream(n_bytes: int, seed: int = 11, t_s: float = 1.7e9) -> bytes:
    """``n_bytes`` of a multi-touch pad's frames on a line that corrupts every fourth one.

    Each frame is ``ABS_MT_POSITION_X``, ``ABS_X`` (the same x, a random walk of +-5 counts),
    ``MSC_TIMESTAMP`` and ``SYN_REPORT``, stamped ``t_s``; in every fourth frame each event is
    followed by 1-8 random bytes, so a decoder must hunt and realign four times per such frame.
    Deterministic for a ``seed``; the input of the decoder's linearity test and benchmark.
    """
    rng = random.Random(seed)
    out = bytearray()
    x = 1000
    while len(out) < n_bytes:
        for i in range(4):
            x += rng.randint(-5, 5)
            for type_, code, value in ((EV_ABS, ABS_MT_POSITION_X, x), (EV_ABS, ABS_X, x),
                                       (EV_MSC, MSC_TIMESTAMP, 7000), (EV_SYN, SYN_REPORT, 0)):
                out += _ev(t_s, type_, code, value)
                if i == 3:
                    out += rng.randbytes(rng.randint(1, 8))
    return bytes(out[:n_bytes])


class PtyLink:
    """A raw pty whose slave end is reachable at ``path`` (a symlink), re-creatable."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.master = -1
        self.slave = -1
        self._pending = bytearray()
        self.overflowed = False
        self.create()

    def create(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = self.path.with_name(self.path.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.path)
        self.master, self.slave = master, slave
        self._pending.clear()
        self.overflowed = False

    def hang_up(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = -1

    def send(self, frame: bytes) -> bool:
        """Queue one whole frame (dropped if the queue is full) and write what fits."""
        if len(self._pending) + len(frame) > _PENDING_MAX:
            self.overflowed = True
            self.flush()
            return False
        self._pending += frame
        self.flush()
        return True

    def flush(self) -> None:
        if self.master < 0 or not self._pending:
            return
        try:
            n = os.write(self.master, self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        del self._pending[:n]

    def close(self) -> None:
        self.hang_up()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


class _PadState:
    def __init__(self, mode: str) -> None:
        self.mode = mode
        self.x = ABS_RANGE // 2
        self.y = ABS_RANGE // 2
        self.touch = False
        self.touch_changed = False
        self.du = 0.0  # pending motion, counts
        self.dv = 0.0
        self.swipe: tuple[float, float, float] | None = None  # du/s, dv/s, end time
        # mt pads: the second finger (slot 1), the click, and what the kernel last sent
        self.f2 = _Finger()
        self.left = False
        self.since = [0, 0]  # when each finger went down (oldest drives the pointer)
        self.tids = [-1, -1]
        self.next_tid = 100
        self.slot = 0
        # (slot or -1, code) -> value; the kernel's initial state: no finger, no key held
        self.sent: dict[tuple[int, int], int] = {
            (0, ABS_MT_TRACKING_ID): -1, (1, ABS_MT_TRACKING_ID): -1, (-1, BTN_LEFT): 0,
            (-1, BTN_TOUCH): 0, (-1, BTN_TOOL_FINGER): 0, (-1, BTN_TOOL_DOUBLETAP): 0}


class _Finger:
    def __init__(self) -> None:
        self.x = ABS_RANGE // 2 + 400
        self.y = ABS_RANGE // 2
        self.down = False
        self.du = 0.0
        self.dv = 0.0


class TouchpadEvdevEmulator:
    """Five emulated evdev touchpads under ``directory`` (paths :attr:`paths`)."""

    def __init__(self, directory: str | os.PathLike[str], modes: Sequence[str] = ("abs",) * 5,
                 rate_hz: float = 100.0) -> None:
        self.directory = Path(directory)
        self.rate_hz = rate_hz
        self._pads = [_PadState(m) for m in modes]
        self._links = [PtyLink(self.directory / f"T{i}") for i in range(len(modes))]
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._frozen = False
        self._t0 = time.monotonic()
        self.frames_sent = 0
        self._thread = threading.Thread(target=self._run, name="evdev-emulator", daemon=True)
        self._thread.start()

    @property
    def paths(self) -> tuple[str, ...]:
        return tuple(str(link.path) for link in self._links)

    # -- scripting ------------------------------------------------------------------------------
    def set_touch(self, pad: int, down: bool, du: float = 0.0, dv: float = 0.0) -> None:
        """Touch or lift; (du, dv) counts of motion go into the same frame."""
        with self._lock:
            p = self._pads[pad]
            if p.touch != down:
                p.touch, p.touch_changed = down, True
            p.du += du
            p.dv += dv

    def move(self, pad: int, du: float, dv: float) -> None:
        """Move the finger by (du, dv) device counts in the next frame."""
        with self._lock:
            self._pads[pad].du += du
            self._pads[pad].dv += dv

    def swipe(self, pad: int, du_s: float, dv_s: float, duration_s: float) -> None:
        """Touch and move at (du_s, dv_s) counts/s for ``duration_s``, then lift."""
        with self._lock:
            p = self._pads[pad]
            if not p.touch:
                p.touch, p.touch_changed = True, True
            p.swipe = (du_s, dv_s, time.monotonic() + duration_s)

    def set_second_finger(self, pad: int, down: bool, du: float = 0.0, dv: float = 0.0) -> None:
        """``mt`` pads: put down or lift a second finger (slot 1); (du, dv) counts of its
        motion go into the same frame."""
        with self._lock:
            f = self._pads[pad].f2
            f.down = down
            f.du += du
            f.dv += dv

    def click(self, pad: int, down: bool) -> None:
        """``mt`` pads: press or release the pad's button (BTN_LEFT)."""
        with self._lock:
            self._pads[pad].left = down

    def write_raw(self, pad: int, data: bytes) -> None:
        """Inject arbitrary bytes into a pad's stream (garbage tests)."""
        with self._lock:
            self._links[pad].send(data)

    def send_dropped(self, pad: int) -> None:
        with self._lock:
            self._links[pad].send(_ev(self._now(), EV_SYN, SYN_DROPPED, 0))

    def freeze(self) -> None:
        """Stop emitting (the pads hang)."""
        self._frozen = True

    def unfreeze(self) -> None:
        self._frozen = False

    def unplug(self) -> None:
        """Close every pad's master end (the reader sees the device vanish), then re-create
        the ptys behind the same paths so a reopen finds a live device."""
        with self._lock:
            for link in self._links:
                link.hang_up()
            for link in self._links:
                link.create()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for link in self._links:
            link.close()

    def __enter__(self) -> TouchpadEvdevEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- emission -------------------------------------------------------------------------------
    def _now(self) -> float:
        return 1_700_000_000.0 + time.monotonic() - self._t0

    def _run(self) -> None:
        period = 1.0 / self.rate_hz

        def tick() -> None:
            if self._frozen:
                return
            with self._lock:
                for pad, link in zip(self._pads, self._links, strict=True):
                    self._emit(pad, link, period)

        run_periodic(self._stop, period, tick)

    def _emit(self, p: _PadState, link: PtyLink, period: float) -> None:
        t = self._now()
        if link.overflowed and link.send(_ev(t, EV_SYN, SYN_DROPPED, 0)):
            link.overflowed = False
        if p.swipe is not None:
            du_s, dv_s, end = p.swipe
            p.du += du_s * period
            p.dv += dv_s * period
            if time.monotonic() >= end:
                p.swipe = None
                p.touch, p.touch_changed = False, True
        out = [_ev(t, EV_MSC, MSC_TIMESTAMP, int((t - int(t)) * 1e6))]
        idu, idv = int(p.du), int(p.dv)
        p.du -= idu
        p.dv -= idv
        if p.mode == "mt":
            self._emit_mt(p, t, idu, idv, out)
        elif p.mode == "rel":
            if idu:
                out.append(_ev(t, EV_REL, REL_X, idu))
            if idv:
                out.append(_ev(t, EV_REL, REL_Y, idv))
            if p.touch_changed:
                out.append(_ev(t, EV_KEY, BTN_TOUCH, int(p.touch)))
        else:
            if p.touch_changed and p.touch:
                out.append(_ev(t, EV_KEY, BTN_TOUCH, 1))
            if p.touch and (idu or idv or p.touch_changed):
                p.x = min(ABS_RANGE, max(0, p.x + idu))
                p.y = min(ABS_RANGE, max(0, p.y + idv))
                out.append(_ev(t, EV_ABS, ABS_X, p.x))
                out.append(_ev(t, EV_ABS, ABS_Y, p.y))
            if p.touch_changed and not p.touch:
                out.append(_ev(t, EV_KEY, BTN_TOUCH, 0))
        p.touch_changed = False
        out.append(_ev(t, EV_SYN, SYN_REPORT, 0))
        if link.send(b"".join(out)):
            self.frames_sent += 1

    @staticmethod
    def _emit_mt(p: _PadState, t: float, idu: int, idv: int, out: list[bytes]) -> None:
        """One frame of a multi-touch pad, changed values only, in the kernel's order."""

        def put(type_: int, code: int, value: int, slot: int = -1) -> None:
            if p.sent.get((slot, code)) == value:
                return
            if slot >= 0 and p.slot != slot:
                p.slot = slot
                out.append(_ev(t, EV_ABS, ABS_MT_SLOT, slot))
            p.sent[(slot, code)] = value
            out.append(_ev(t, type_, code, value))

        f2 = p.f2
        i2u, i2v = int(f2.du), int(f2.dv)
        f2.du -= i2u
        f2.dv -= i2v
        fingers = []
        for slot, down, du, dv in ((0, p.touch, idu, idv), (1, f2.down, i2u, i2v)):
            if down and p.tids[slot] < 0:
                p.tids[slot], p.next_tid = p.next_tid, p.next_tid + 1
                p.since[slot] = p.tids[slot]
            elif not down:
                p.tids[slot] = -1
            put(EV_ABS, ABS_MT_TRACKING_ID, p.tids[slot], slot)
            if down:
                f = p if slot == 0 else f2
                f.x = min(ABS_RANGE, max(0, f.x + du))
                f.y = min(ABS_RANGE, max(0, f.y + dv))
                put(EV_ABS, ABS_MT_POSITION_X, f.x, slot)
                put(EV_ABS, ABS_MT_POSITION_Y, f.y, slot)
                fingers.append((p.since[slot], f))
        put(EV_KEY, BTN_LEFT, int(p.left))
        put(EV_KEY, BTN_TOUCH, int(bool(fingers)))
        put(EV_KEY, BTN_TOOL_FINGER, int(len(fingers) == 1))
        put(EV_KEY, BTN_TOOL_DOUBLETAP, int(len(fingers) == 2))
        if fingers:
            oldest = min(fingers, key=lambda sf: sf[0])[1]
            put(EV_ABS, ABS_X, oldest.x)
            put(EV_ABS, ABS_Y, oldest.y)
