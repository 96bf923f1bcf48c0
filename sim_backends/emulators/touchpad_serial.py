"""Emulator of the serial touchpad board (the tpc-hw serial pad protocol, version 1).

Written from the frame table in :mod:`tpc_hw.drivers.touchpad.serial`'s docstring, not from its
codec: only the named constants are shared, and the CRC here is a bitwise CRC-16/CCITT-FALSE
(poly 0x1021, init 0xFFFF) where the codec uses :func:`binascii.crc_hqx`. The board sits on a
raw pty reachable at ``<directory>/ttyTPC`` (a symlink, :class:`PtyLink`), and every tick
(``rate_hz``) sends one REPORT per pad (T0..T4) with the motion since its previous report.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from pathlib import Path

from tpc_hw.drivers.touchpad.serial import FLAG_CONTACT, N_PADS, SYNC, TYPE_REPORT
from tpc_hw.sim_backends.emulators._periodic import Freezable, run_periodic
from tpc_hw.sim_backends.emulators.touchpad_evdev import PtyLink


def crc16_ccitt_false(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def report_frame(seq: int, pad: int, contact: bool, du: int, dv: int, t_ms: int) -> bytes:
    body = bytes([TYPE_REPORT, seq & 0xFF, pad, FLAG_CONTACT if contact else 0])
    body += struct.pack("<hhI", du, dv, t_ms & 0xFFFFFFFF)
    return SYNC + body + struct.pack("<H", crc16_ccitt_false(body))


class TouchpadSerialEmulator(Freezable):
    """The five-pad serial board on a pty at :attr:`path`."""

    def __init__(self, directory: str | os.PathLike[str], rate_hz: float = 100.0) -> None:
        self.link = PtyLink(Path(directory) / "ttyTPC")
        self.rate_hz = rate_hz
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._seq = 0
        self._t0 = time.monotonic()
        self._touch = [False] * N_PADS
        self._pending = [[0.0, 0.0] for _ in range(N_PADS)]
        self._swipes: dict[int, tuple[float, float, float]] = {}
        self.frames_sent = 0
        self._thread = threading.Thread(target=self._run, name="serial-pad-emulator", daemon=True)
        self._thread.start()

    @property
    def path(self) -> str:
        return str(self.link.path)

    def set_touch(self, pad: int, down: bool) -> None:
        with self._lock:
            self._touch[pad] = down

    def move(self, pad: int, du: float, dv: float) -> None:
        with self._lock:
            self._pending[pad][0] += du
            self._pending[pad][1] += dv

    def swipe(self, pad: int, du_s: float, dv_s: float, duration_s: float) -> None:
        with self._lock:
            self._touch[pad] = True
            self._swipes[pad] = (du_s, dv_s, time.monotonic() + duration_s)

    def write_raw(self, data: bytes) -> None:
        with self._lock:
            self.link.send(data)

    def unplug(self) -> None:
        with self._lock:
            self.link.hang_up()
            self.link.create()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.link.close()

    def __enter__(self) -> TouchpadSerialEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz

        def tick() -> None:
            if self.frozen:
                return
            with self._lock:
                self._tick(period)

        run_periodic(self._stop, period, tick)

    def _tick(self, period: float) -> None:
        now = time.monotonic()
        t_ms = int((now - self._t0) * 1000)
        frames = []
        for pad in range(N_PADS):
            swipe = self._swipes.get(pad)
            if swipe is not None:
                self._pending[pad][0] += swipe[0] * period
                self._pending[pad][1] += swipe[1] * period
            du, dv = int(self._pending[pad][0]), int(self._pending[pad][1])
            self._pending[pad][0] -= du
            self._pending[pad][1] -= dv
            frames.append(report_frame(self._seq, pad, self._touch[pad], du, dv, t_ms))
            self._seq += 1
            if swipe is not None and now >= swipe[2]:
                del self._swipes[pad]
                self._touch[pad] = False
        if self.link.send(b"".join(frames)):
            self.frames_sent += 1
