"""An XSens MTi on a pseudo-terminal, speaking Xbus (MTData2, or legacy MTData).

Written from ``shared/reference/xsens_xbus.md`` (Xsens manuals MT0605P.E / MT0100P.N, the
public SDK headers), independently of the driver's codec; only named constants are shared.

* Frames ``FA BID MID LEN DATA CS`` (extended ``LEN = FF, hi, lo`` when the payload is >= 255
  bytes), checksum = two's complement of the sum after the preamble.
* States: after power-up (``start()``) or Reset the MTi sends WakeUp; answered with WakeUpAck
  within ``wakeup_window_s`` it stays in Config, otherwise it enters Measurement with its stored
  configuration (factory default: packet counter, sample time, quaternion at 100 Hz).
* Config state: GoToConfig / GoToMeasurement / ReqDID / ReqProductCode / ReqFWRev / Reset /
  SetOutputConfiguration (echoed in the ack; MTData2 devices) or SetOutputMode /
  SetOutputSettings / ReqDataLength (``legacy=True`` devices) / SetErrorMode. Anything else,
  or a message of the other device generation, answers Error 0x04 (XRV_INVALIDMSG).
* Measurement: MTData2 (or MTData) at the configured rate, packet counter +1 per message,
  SampleTimeFine in 10 kHz ticks. Orientation as quaternion, Euler angles (roll, pitch, yaw,
  degrees) or rotation matrix (column-major), whichever the configuration lists; status word
  or status byte. GNSS PVT (0x7010) and barometer (0x3010) outputs go out in MTData2 messages
  of their own at their configured rates, GNSS stamped ``GNSS_LATENCY_S`` in the past (as
  real MTi-7 captures show).

Motion: a *source* ``t_s -> (quat wxyz, acc m/s^2, gyro rad/s)``; built-in :func:`spin_source`
(a slow turn about the vertical), or :class:`DeviceSource` sampling one IMU of an ImuArray
(e.g. ``SimImu``). Faults: garbage bytes between frames, corrupted frames, an Error message on
demand (:meth:`inject_error`), padding to force the extended-length form, and :meth:`unplug` /
:meth:`replug` (the pty vanishes; ``port`` is a symlink that follows the new pty, like a udev
``/dev/serial/by-id`` link).
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import struct
import threading
import time
import tty
from collections.abc import Callable
from typing import Any

import numpy as np

from tpc_hw.drivers.xsens.messages import (
    MID,
    OUTPUTMODE_CALIB,
    OUTPUTMODE_ORIENT,
    OUTPUTMODE_STATUS,
    OUTPUTSETTINGS_CALIB_ACC_OFF,
    OUTPUTSETTINGS_CALIB_GYR_OFF,
    OUTPUTSETTINGS_CALIB_MAG_OFF,
    OUTPUTSETTINGS_TIMESTAMP_COUNTER,
    XDI_ACCELERATION,
    XDI_EULER_ANGLES,
    XDI_PACKET_COUNTER,
    XDI_QUATERNION,
    XDI_RATE_OF_TURN,
    XDI_ROTATION_MATRIX,
    XDI_SAMPLE_TIME_FINE,
    XDI_STATUS_BYTE,
    XDI_STATUS_WORD,
)

Motion = tuple[Any, Any, Any]
Source = Callable[[float], Motion]
FACTORY_CONFIG = ((XDI_PACKET_COUNTER, 0xFFFF), (XDI_SAMPLE_TIME_FINE, 0xFFFF),
                  (XDI_QUATERNION, 100))
STATUS_OK = 0x00000003  # SelfTestOk | OrientationValid
XDI_GNSS_PVT_DATA = 0x7010
XDI_BARO_PRESSURE = 0x3010
OWN_MESSAGE_TYPES = (XDI_GNSS_PVT_DATA, XDI_BARO_PRESSURE)
"""Outputs an MTi-7/MTi-G sends in MTData2 messages of their own, at their own rates (with
the packet counter and sample time, but no IMU data)."""
GNSS_LATENCY_S = 0.045
"""How much older a GNSS PVT message's SampleTimeFine is than the IMU data sent with it."""
ERR_INVALIDMSG = 4


def spin_source(rate_rad_s: float = 0.5, g: float = 9.81) -> Source:
    """Turning about the vertical at ``rate_rad_s``: q = (cos(wt/2), 0, 0, sin(wt/2))."""

    def src(t: float) -> Motion:
        half = 0.5 * rate_rad_s * t
        return (math.cos(half), 0.0, 0.0, math.sin(half)), (0.0, 0.0, g), (0.0, 0.0, rate_rad_s)

    return src


class DeviceSource:
    """One IMU (``index``) of an ImuArray device, read on every sample."""

    def __init__(self, device: Any, index: int) -> None:
        self.device, self.index = device, index

    def __call__(self, t: float) -> Motion:
        f = self.device.read()
        i = self.index
        return tuple(f.quat[i]), tuple(f.acc[i]), tuple(f.gyro[i])


def _frame(mid: int, data: bytes = b"", bid: int = 0xFF) -> bytes:
    n = len(data)
    length = bytes([n]) if n < 255 else bytes([0xFF, n >> 8, n & 0xFF])
    body = bytes([bid, mid]) + length + data
    return b"\xfa" + body + bytes([(256 - sum(body) % 256) % 256])


def _reals(values: Any, precision: int) -> bytes:
    out = b""
    for v in values:
        v = float(v)
        if precision == 0:
            out += struct.pack(">f", v)
        elif precision == 3:
            out += struct.pack(">d", v)
        elif precision == 1:
            out += struct.pack(">i", int(round(v * (1 << 20))))
        else:  # 16.32: 4-byte fraction, then 2-byte signed integer part
            fixed = int(round(v * (1 << 32)))
            out += struct.pack(">Ih", fixed & 0xFFFFFFFF, fixed >> 32)
    return out


class MtiEmulator:
    """One emulated MTi; ``port`` is the path a driver opens (a symlink to the pty slave)."""

    def __init__(
        self,
        link_path: str,
        *,
        device_id: int = 0x03880001,
        product_code: str = "MTi-300-2A8G4",
        legacy: bool = False,
        source: Source | None = None,
        seed: int = 0,
        wakeup_window_s: float = 0.5,
        garbage_prob: float = 0.0,
        corrupt_prob: float = 0.0,
        pad_to_extended: bool = False,
    ) -> None:
        self.port = link_path
        self.device_id = device_id
        self.product_code = product_code
        self.legacy = legacy
        self.source = source or spin_source()
        self.rng = np.random.default_rng(seed)
        self.wakeup_window_s = wakeup_window_s
        self.garbage_prob = garbage_prob
        self.corrupt_prob = corrupt_prob
        self.pad_to_extended = pad_to_extended
        self.output_config: tuple[tuple[int, int], ...] = FACTORY_CONFIG
        self.output_mode = OUTPUTMODE_ORIENT
        self.output_settings = OUTPUTSETTINGS_TIMESTAMP_COUNTER
        self.state = "off"
        self.counter = 0
        self.sent_data = 0
        self.received: list[int] = []
        self.frozen = False
        self._rx = b""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master = self._slave = -1
        self._t0 = time.monotonic()
        self._next_sample = 0.0
        self._wakeup_deadline: float | None = None
        self._pending_errors: list[bytes] = []
        self._make_pty()

    # -- pty ---------------------------------------------------------------------------------
    def _make_pty(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        tmp = self.port + ".tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(self._slave), tmp)
        os.replace(tmp, self.port)

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1

    def unplug(self) -> None:
        """The device vanishes: the pty is closed (readers of the port get an I/O error)."""
        with self._lock:
            self._close_pty()
            self.state = "off"

    def replug(self) -> None:
        """A new pty behind the same ``port`` link, device powered up again (sends WakeUp)."""
        with self._lock:
            self._close_pty()
            self._make_pty()
            self._rx = b""
            self._power_up()

    # -- lifecycle ---------------------------------------------------------------------------
    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _power_up(self) -> None:
        self.state = "wakeup"
        self._wakeup_deadline = self._now() + self.wakeup_window_s
        self._write(_frame(MID.WakeUp))

    def start(self, tick_s: float = 0.001) -> None:
        """Power up and serve in a background thread."""
        with self._lock:
            self._power_up()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(tick_s,), name="mti-emu",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        with self._lock:
            self._close_pty()
        if os.path.lexists(self.port):
            os.unlink(self.port)

    def freeze(self) -> None:
        """Stop sending data (the port stays open, the device is silent)."""
        self.frozen = True

    def inject_error(self, code: int, detail: bytes = b"") -> None:
        """Send an Error (0x42) message with this code at the next tick."""
        with self._lock:
            self._pending_errors.append(bytes([code]) + detail)

    def __enter__(self) -> MtiEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- I/O ---------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        if self._master < 0:
            return
        if self.garbage_prob and self.rng.random() < self.garbage_prob:
            data = self.rng.integers(0, 256, int(self.rng.integers(1, 12)), dtype=np.uint8
                                     ).tobytes() + data
        if self.corrupt_prob and self.rng.random() < self.corrupt_prob and len(data) > 4:
            b = bytearray(data)
            b[int(self.rng.integers(1, len(b)))] ^= 1 << int(self.rng.integers(0, 8))
            data = bytes(b)
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
                view = view[n:]
            except OSError:
                return  # buffer full (nobody reads) or gone: a UART loses the bytes too

    def _run(self, tick_s: float) -> None:
        while not self._stop.is_set():
            with self._lock:
                master = self._master
            if master < 0:
                time.sleep(tick_s)
                continue
            try:
                ready, _, _ = select.select([master], [], [], tick_s)
            except (OSError, ValueError):
                continue
            with self._lock:
                if self._master != master:
                    continue
                if ready:
                    try:
                        chunk = os.read(master, 4096)
                    except (BlockingIOError, InterruptedError):
                        chunk = b""
                    except OSError:
                        chunk = b""  # no reader on the slave side yet
                    self._rx += chunk
                    self._parse()
                self._tick()

    def _parse(self) -> None:
        rx = self._rx
        while True:
            i = rx.find(b"\xfa")
            if i < 0:
                rx = b""
                break
            rx = rx[i:]
            if len(rx) < 5:
                break
            if rx[3] == 0xFF:
                if len(rx) < 7:
                    break
                n, start = (rx[4] << 8) | rx[5], 6
            else:
                n, start = rx[3], 4
            total = start + n + 1
            if len(rx) < total:
                break
            if sum(rx[1:total]) % 256 != 0:
                rx = rx[1:]
                continue
            self._handle(rx[2], rx[start:start + n])
            rx = rx[total:]
        self._rx = rx

    def _reply(self, mid: int, data: bytes = b"") -> None:
        self._write(_frame(mid, data))

    def _error(self, code: int) -> None:
        self._reply(MID.Error, bytes([code]))

    def _handle(self, mid: int, data: bytes) -> None:
        self.received.append(mid)
        if mid == MID.WakeUpAck:  # outside the wake-up window: ignored (assumed, not documented)
            if self.state == "wakeup":
                self.state = "config"
            return
        if mid == MID.GoToConfig:
            self.state = "config"
            self._reply(MID.GoToConfigAck)
            return
        if mid == MID.Reset:
            self._reply(MID.ResetAck)
            self._power_up()
            return
        if self.state != "config":
            if mid != MID.GoToMeasurement:
                self._error(ERR_INVALIDMSG)
            else:
                self._reply(MID.GoToMeasurementAck)
            return
        if mid == MID.GoToMeasurement:
            # the state changes before the ack leaves, so whoever has the ack sees it (data
            # only starts with the next tick, after the ack on the wire)
            self._enter_measurement()
            self._reply(MID.GoToMeasurementAck)
        elif mid == MID.ReqDID:
            self._reply(MID.DeviceID, struct.pack(">I", self.device_id))
        elif mid == MID.ReqProductCode:
            self._reply(MID.ProductCode, self.product_code.encode("ascii"))
        elif mid == MID.ReqFWRev:
            self._reply(MID.FirmwareRev, bytes([1, 8, 2]))
        elif mid == MID.SetErrorMode:
            self._reply(MID.SetErrorModeAck)
        elif mid == MID.SetOutputConfiguration and not self.legacy:
            if data:
                if len(data) % 4:
                    self._error(33)  # XRV_INVALIDPARAM
                    return
                entries = [struct.unpack_from(">HH", data, i) for i in range(0, len(data), 4)]
                self.output_config = tuple(e for e in entries if e[0] != 0)
            payload = b"".join(struct.pack(">HH", d, f) for d, f in self.output_config)
            self._reply(MID.SetOutputConfigurationAck, payload or b"\x00\x00\x00\x00")
        elif mid == MID.SetOutputMode and self.legacy:
            if len(data) == 2:
                self.output_mode = struct.unpack(">H", data)[0]
            self._reply(MID.SetOutputModeAck, struct.pack(">H", self.output_mode))
        elif mid == MID.SetOutputSettings and self.legacy:
            if len(data) == 4:
                self.output_settings = struct.unpack(">I", data)[0]
            self._reply(MID.SetOutputSettingsAck, struct.pack(">I", self.output_settings))
        elif mid == MID.ReqDataLength and self.legacy:
            self._reply(MID.DataLength, struct.pack(">H", len(self._legacy_payload(0.0))))
        else:
            self._error(ERR_INVALIDMSG)

    def _enter_measurement(self) -> None:
        self.state = "measurement"
        self._next_sample = self._now()

    def _rate_hz(self) -> float:
        if self.legacy:
            return 100.0
        rates = [f for d, f in self.output_config if 0 < f < 0xFFFF]
        return float(max(rates)) if rates else 100.0

    def _tick(self) -> None:
        while self._pending_errors:
            self._reply(MID.Error, self._pending_errors.pop(0))
        now = self._now()
        deadline = self._wakeup_deadline
        if self.state == "wakeup" and deadline is not None and now >= deadline:
            self._enter_measurement()
        if self.state != "measurement" or self.frozen:
            return
        period = 1.0 / self._rate_hz()
        if now - self._next_sample > 50 * period:  # nobody read for a while: skip ahead
            self._next_sample = now
        while self._next_sample <= now:
            t = self._next_sample
            if self.legacy:
                self._reply(MID.MTData, self._legacy_payload(t))
            else:
                self._reply(MID.MTData2, self._mtdata2_payload(t))
                self._own_messages(t, period)
            self.counter = (self.counter + 1) & 0xFFFF
            self.sent_data += 1
            self._next_sample += period

    def _own_messages(self, t: float, period: float) -> None:
        """GNSS / barometer messages due with the IMU message of time ``t``."""
        k = round(t / period)
        for did, freq in self.output_config:
            typ = did & 0xFFF0
            if typ not in OWN_MESSAGE_TYPES or not 0 < freq < 0xFFFF:
                continue
            if k % max(1, round(1.0 / (period * freq))):
                continue
            stamp = t - GNSS_LATENCY_S if typ == XDI_GNSS_PVT_DATA else t
            body = struct.pack(">HBH", XDI_PACKET_COUNTER, 2, self.counter)
            body += struct.pack(">HBI", XDI_SAMPLE_TIME_FINE, 4,
                                int(max(0.0, stamp) * 10_000) & 0xFFFFFFFF)
            if typ == XDI_GNSS_PVT_DATA:
                body += struct.pack(">HB", did, 94) + bytes(94)
            else:
                body += struct.pack(">HBI", did, 4, 101_325)
            self._reply(MID.MTData2, body)

    def _mtdata2_payload(self, t: float) -> bytes:
        quat, acc, gyro = self.source(t)
        out = b""
        for did, _freq in self.output_config:
            typ, prec = did & 0xFFF0, did & 0x3
            if typ in OWN_MESSAGE_TYPES:
                continue
            if typ == XDI_PACKET_COUNTER:
                content = struct.pack(">H", self.counter)
            elif typ == XDI_SAMPLE_TIME_FINE:
                content = struct.pack(">I", int(t * 10_000) & 0xFFFFFFFF)
            elif typ == XDI_QUATERNION:
                content = _reals(quat, prec)
            elif typ == XDI_EULER_ANGLES:
                w, x, y, z = quat
                roll = math.degrees(math.atan2(2 * (y * z + w * x), 2 * (w * w + z * z) - 1))
                pitch = -math.degrees(math.asin(max(-1.0, min(1.0, 2 * (x * z - w * y)))))
                yaw = math.degrees(math.atan2(2 * (x * y + w * z), 2 * (w * w + x * x) - 1))
                content = _reals((roll, pitch, yaw), prec)
            elif typ == XDI_ROTATION_MATRIX:
                w, x, y, z = quat
                rows = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
                        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
                        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
                content = _reals([rows[i][j] for j in range(3) for i in range(3)], prec)
            elif typ == XDI_ACCELERATION:
                content = _reals(acc, prec)
            elif typ == XDI_RATE_OF_TURN:
                content = _reals(gyro, prec)
            elif typ == XDI_STATUS_WORD:
                content = struct.pack(">I", STATUS_OK)
            elif typ == XDI_STATUS_BYTE:
                content = struct.pack(">B", STATUS_OK & 0xFF)
            else:
                continue
            out += struct.pack(">HB", did, len(content)) + content
        while self.pad_to_extended and len(out) < 300:  # ids no decoder knows
            pad = min(255, 300 - len(out))
            out += struct.pack(">HB", 0x7F00, pad) + bytes(pad)
        return out

    def _legacy_payload(self, t: float) -> bytes:
        """Float32 only: calibrated acc/gyr/mag (unless disabled), quaternion, status, counter."""
        quat, acc, gyro = self.source(t)
        mode, s = self.output_mode, self.output_settings
        out = b""
        if mode & OUTPUTMODE_CALIB:
            if not s & OUTPUTSETTINGS_CALIB_ACC_OFF:
                out += _reals(acc, 0)
            if not s & OUTPUTSETTINGS_CALIB_GYR_OFF:
                out += _reals(gyro, 0)
            if not s & OUTPUTSETTINGS_CALIB_MAG_OFF:
                out += _reals((0.3, 0.0, -0.5), 0)
        if mode & OUTPUTMODE_ORIENT:
            out += _reals(quat, 0)
        if mode & OUTPUTMODE_STATUS:
            out += bytes([0x01])
        if s & OUTPUTSETTINGS_TIMESTAMP_COUNTER:
            out += struct.pack(">H", self.counter)
        return out


def main(argv: list[str] | None = None) -> int:
    """Serve emulated MTi devices on pty links for a while (manual tests of tools)::

        python -m tpc_hw.sim_backends.emulators.xsens_mti /tmp/mti0 /tmp/mti1 --seconds 60
    """
    import argparse

    ap = argparse.ArgumentParser(description="emulated XSens MTi on pseudo-terminals")
    ap.add_argument("links", nargs="+", help="symlink path(s) to create, one per device")
    ap.add_argument("--seconds", type=float, default=60.0, help="run time (default 60 s)")
    ap.add_argument("--legacy", action="store_true", help="legacy MTData device (mark <= 3)")
    args = ap.parse_args(argv)
    emus = [MtiEmulator(p, device_id=0x03880001 + i, legacy=args.legacy)
            for i, p in enumerate(args.links)]
    try:
        for e in emus:
            e.start()
            print(f"MTi 0x{e.device_id:08X} on {e.port} -> {os.readlink(e.port)}", flush=True)
        time.sleep(max(0.0, args.seconds))
    except KeyboardInterrupt:
        pass
    finally:
        for e in emus:
            e.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
