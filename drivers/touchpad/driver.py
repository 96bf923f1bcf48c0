"""Touchpad backends: ``touchpad.evdev`` (five Linux evdev nodes) and ``touchpad.serial`` (one
link carrying the five pads in our serial protocol, :mod:`.serial`).

Both run one I/O thread that feeds the sans-I/O codec and accumulates, per pad (T0..T4), the
motion in pixels since the previous ``read()`` and the contact flag; ``read()`` never blocks. A
:class:`~tpc_hw.samples.TouchFrame` is stamped on the injected clock: ``t_host_ns`` is the time
the *least recently heard* pad was last heard from (so one silent pad makes the frame stale),
``seq`` counts updates received, ``t_device_s`` is the newest device time. Before every pad has
been heard once, ``read()`` returns WAITING_FOR_FIRST_READ with NaN motion.

Liveness: evdev pads only speak when touched, so on a real ``/dev/input`` node the thread
confirms the device every ``heartbeat_s`` with the ``EVIOCGVERSION`` ioctl (ENODEV when
unplugged); a stream that is not an evdev node (pipe, pty, replay) is alive only while events
come. Serial pads report at a fixed rate, touched or not. A vanished device (EOF, EIO, ENODEV,
pyserial error) puts the backend in ERROR; ``recover()`` reopens it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.drivers.threads import start_thread, stop_threads
from tpc_hw.drivers.touchpad.evdev import EvdevDecoder, PadReport
from tpc_hw.drivers.touchpad.serial import N_PADS, SerialPadDecoder, SerialPadReport
from tpc_hw.errors import ConfigError, DeviceIOError, NotConnectedError
from tpc_hw.interfaces import Device
from tpc_hw.kinds.touchpads import TOUCHPADS
from tpc_hw.samples import PAD_NAMES, Stamp, TouchFrame

EVIOCGVERSION = 0x80044501  # _IOR('E', 0x01, int)
EVIOCGRAB = 0x40044590  # _IOW('E', 0x90, int)
READ_CHUNK = 24 * 64


def _five(values: Sequence[Any], key: str) -> None:
    if len(values) != N_PADS:
        raise ConfigError(f"expected {N_PADS} values (T0..T4), got {len(values)}", key=key)


@dataclass(frozen=True)
class EvdevTouchpadsConfig:
    """Five evdev nodes, one per pad (udev symlinks are the usual way to name them)."""

    paths: tuple[str, ...] = tuple(f"/dev/input/tpc-{p}" for p in PAD_NAMES)
    modes: tuple[Literal["abs", "rel"], ...] = ("abs",) * N_PADS
    """``abs``: positions (multi-touch slots, or ABS_X/ABS_Y), motion while a finger is down;
    ``rel``: REL_X/REL_Y counts."""
    scale_px: tuple[float, ...] = (1.0,) * N_PADS
    """Pixels per device count, per pad."""
    grab: bool = True
    """EVIOCGRAB real nodes so the pads do not also move the desktop pointer."""
    finger_slot: int = ranged(-1, -1, 63, "multi-touch pads: -1 the first finger down drives "
                              "the pad (then the next oldest), n only the finger in slot n")
    heartbeat_s: float = ranged(0.05, 0.005, 1.0, "liveness check period of real nodes, s")

    def __post_init__(self) -> None:
        _five(self.paths, "paths")
        _five(self.modes, "modes")
        _five(self.scale_px, "scale_px")
        for m in self.modes:
            if m not in ("abs", "rel"):
                raise ConfigError(f"expected 'abs' or 'rel', got {m!r}", key="modes")


@dataclass(frozen=True)
class SerialTouchpadsConfig:
    """One serial link (a device path or any pyserial URL) carrying T0..T4."""

    port: str = "/dev/ttyACM0"
    baudrate: int = ranged(115200, 1200, 12_000_000, "bit/s")
    scale_px: tuple[float, ...] = (1.0,) * N_PADS
    read_timeout_s: float = ranged(0.02, 0.001, 1.0, "I/O thread poll period, s")

    def __post_init__(self) -> None:
        _five(self.scale_px, "scale_px")


class _Pad:
    """Per-pad accumulation of motion (pixels) since the last read."""

    __slots__ = ("du", "dv", "contact", "has_touch_key", "heard_ns", "moved")

    def __init__(self) -> None:
        self.du = 0.0
        self.dv = 0.0
        self.contact = False
        self.has_touch_key = False
        self.heard_ns: int | None = None
        self.moved = False

    def take(self) -> tuple[float, float, bool]:
        du, dv = self.du, self.dv
        contact = self.contact if self.has_touch_key else self.moved
        self.du = self.dv = 0.0
        self.moved = False
        return du, dv, contact


class _TouchpadsBase(Device[TouchFrame]):
    protocol = "touchpads"

    def __init__(self, config: Any = None, *, clock: Any = None, name: str = "", seed: int = 0):
        super().__init__(config, clock=clock, name=name, seed=seed)
        self._pads = [_Pad() for _ in range(N_PADS)]
        self._acc = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._io_error: DeviceIOError | None = None
        self._updates = 0
        self._t_device: float | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    def _on_open(self) -> None:
        self._pads = [_Pad() for _ in range(N_PADS)]
        self._t_device = None
        self._io_error = None
        self._open_transport()
        self._thread = start_thread(self._stop, self._run, f"{self.name}-io")

    def _on_close(self) -> None:
        stop_threads(self._stop, [self._thread])
        self._thread = None
        self._close_transport()

    def _on_recover(self) -> None:
        self._on_close()
        self._on_open()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._poll()
            except DeviceIOError as exc:
                self._io_error = exc
                return
            except OSError as exc:  # anything else the OS says about the transport
                self._io_error = DeviceIOError(f"{self.name}: transport failed: {exc}")
                return

    # -- reading ------------------------------------------------------------------------------
    def _read(self) -> TouchFrame:
        if self._io_error is not None:
            raise self._io_error
        if self._thread is None:
            raise NotConnectedError(f"{self.name}: not open")
        with self._acc:
            heard = [p.heard_ns for p in self._pads]
            if any(h is None for h in heard):
                return TOUCHPADS.waiting(self)
            taken = [p.take() for p in self._pads]
            stamp = Stamp(self._updates, min(heard), self._t_device)  # type: ignore[type-var]
        du = np.array([t[0] for t in taken])
        dv = np.array([t[1] for t in taken])
        contact = np.array([t[2] for t in taken], dtype=bool)
        return TouchFrame(stamp, du, dv, contact)

    def _heard(self, pad: int, t_ns: int) -> None:
        """Call with ``self._acc`` held."""
        self._pads[pad].heard_ns = t_ns
        self._updates += 1

    # -- to implement -------------------------------------------------------------------------
    def _open_transport(self) -> None:
        raise NotImplementedError

    def _close_transport(self) -> None:
        raise NotImplementedError

    def _poll(self) -> None:
        """Wait (bounded) for input, decode it and accumulate; DeviceIOError if gone."""
        raise NotImplementedError


class EvdevTouchpads(_TouchpadsBase):
    """Backend ``touchpad.evdev``: five evdev streams (real nodes, ptys or pipes)."""

    config_class = EvdevTouchpadsConfig

    def __init__(self, config: Any = None, *, clock: Any = None, name: str = "", seed: int = 0):
        super().__init__(config, clock=clock, name=name, seed=seed)
        self._fds: list[int] = []
        self._is_node: list[bool] = []
        self._decoders: list[EvdevDecoder] = []
        self._next_beat_ns = 0

    @property
    def decoders(self) -> list[EvdevDecoder]:
        """The per-pad codecs (error and drop counters)."""
        return self._decoders

    def _open_transport(self) -> None:
        cfg: EvdevTouchpadsConfig = self.config
        fds: list[int] = []
        try:
            for path in cfg.paths:
                fds.append(os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY))
        except OSError as exc:
            for fd in fds:
                os.close(fd)
            raise DeviceIOError(f"{self.name}: cannot open {exc.filename}: {exc.strerror}") from exc
        self._fds = fds
        self._is_node = []
        for fd in fds:
            try:
                fcntl.ioctl(fd, EVIOCGVERSION, b"\0\0\0\0")
                node = True
            except OSError:
                node = False
            if node and cfg.grab:
                # someone else may hold the grab: we still read the events
                with contextlib.suppress(OSError):
                    fcntl.ioctl(fd, EVIOCGRAB, 1)
            self._is_node.append(node)
        self._decoders = [EvdevDecoder(finger_slot=cfg.finger_slot) for _ in fds]
        self._next_beat_ns = 0

    def _close_transport(self) -> None:
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds = []

    def _poll(self) -> None:
        cfg: EvdevTouchpadsConfig = self.config
        ready, _, _ = select.select(self._fds, [], [], cfg.heartbeat_s)
        now = self.clock.now_ns()
        for fd in ready:
            i = self._fds.index(fd)
            try:
                data = os.read(fd, READ_CHUNK)
            except BlockingIOError:
                continue
            except OSError as exc:
                raise DeviceIOError(
                    f"{self.name}: {PAD_NAMES[i]} ({cfg.paths[i]}) vanished: "
                    f"{errno.errorcode.get(exc.errno or 0, exc.errno)} {exc.strerror}") from exc
            if not data:
                raise DeviceIOError(f"{self.name}: {PAD_NAMES[i]} ({cfg.paths[i]}): end of stream")
            reports = self._decoders[i].feed(data)
            if reports:
                with self._acc:
                    for r in reports:
                        self._apply(i, r)
                        self._heard(i, now)
        if now >= self._next_beat_ns:
            self._next_beat_ns = now + round(cfg.heartbeat_s * 1e9)
            for i, fd in enumerate(self._fds):
                if not self._is_node[i]:
                    continue
                try:
                    fcntl.ioctl(fd, EVIOCGVERSION, b"\0\0\0\0")
                except OSError as exc:
                    raise DeviceIOError(
                        f"{self.name}: {PAD_NAMES[i]} ({cfg.paths[i]}) vanished: {exc.strerror}"
                    ) from exc
                with self._acc:
                    self._heard(i, now)

    def _apply(self, i: int, r: PadReport) -> None:
        """Accumulate one frame of pad ``i`` (``self._acc`` held)."""
        cfg: EvdevTouchpadsConfig = self.config
        pad = self._pads[i]
        scale = cfg.scale_px[i]
        if r.t_s:
            self._t_device = r.t_s if self._t_device is None else max(self._t_device, r.t_s)
        if r.contact is not None:
            pad.has_touch_key = True
            pad.contact = r.contact
        dx, dy = (r.rel_x, r.rel_y) if cfg.modes[i] == "rel" else (r.abs_dx, r.abs_dy)
        if dx or dy:
            pad.du += dx * scale
            pad.dv += dy * scale
            pad.moved = True


class SerialTouchpads(_TouchpadsBase):
    """Backend ``touchpad.serial``: the five pads on one link, our protocol (:mod:`.serial`)."""

    config_class = SerialTouchpadsConfig

    def __init__(self, config: Any = None, *, clock: Any = None, name: str = "", seed: int = 0):
        super().__init__(config, clock=clock, name=name, seed=seed)
        self._port: Any = None
        self.decoder = SerialPadDecoder()

    def _open_transport(self) -> None:
        import serial  # pyserial, imported on use

        cfg: SerialTouchpadsConfig = self.config
        try:
            self._port = serial.serial_for_url(cfg.port, baudrate=cfg.baudrate,
                                               timeout=cfg.read_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceIOError(f"{self.name}: cannot open {cfg.port}: {exc}") from exc
        self.decoder = SerialPadDecoder()

    def _close_transport(self) -> None:
        if self._port is not None:
            with contextlib.suppress(Exception):  # closing a dead port must not raise
                self._port.close()
        self._port = None

    def _poll(self) -> None:
        import serial

        try:
            data = self._port.read(max(1, self._port.in_waiting))
        except (serial.SerialException, OSError) as exc:
            raise DeviceIOError(f"{self.name}: {self.config.port} vanished: {exc}") from exc
        if not data:
            return
        now = self.clock.now_ns()
        reports = self.decoder.feed(data)
        if reports:
            with self._acc:
                for r in reports:
                    self._apply(r)
                    self._heard(r.pad, now)

    def _apply(self, r: SerialPadReport) -> None:
        pad = self._pads[r.pad]
        scale = self.config.scale_px[r.pad]
        pad.has_touch_key = True
        pad.contact = r.contact
        pad.du += r.du * scale
        pad.dv += r.dv * scale
        self._t_device = r.t_device_s
