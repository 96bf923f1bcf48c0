"""One XSens MTi over pyserial: configuration handshake and a reader thread.

Start-up (reference ``xsens_xbus.md`` §5.4): flush input; GoToConfig, repeated while MTData
keeps streaming, until its ack; ReqDID (and ReqProductCode); SetOutputConfiguration with the
MTData2 outputs, checking the echoed configuration; if the device answers Error 0x04
(XRV_INVALIDMSG) it is a legacy (mark <= 3) device, so SetOutputMode / SetOutputSettings for
legacy MTData (calibrated acc + gyr, quaternion, status, sample counter, float32) instead;
GoToMeasurement. Handshake deadlines are wall-clock (the serial line is real I/O, whatever
clock the samples are stamped with).

The reader thread parses the stream, decodes MTData2 / MTData into :class:`ImuSample`, stamps
each with the injected clock, and records Error (0x42) messages with their meaning. A failing
port (unplugged USB adapter) ends the thread with a :class:`~tpc_hw.errors.DeviceIOError`.
"""

from __future__ import annotations

import collections
import contextlib
import struct
import threading
import time
from dataclasses import dataclass

import serial

from tpc_hw.clock import Clock
from tpc_hw.drivers.xsens.codec import XbusMessage, XbusParser, build_frame
from tpc_hw.drivers.xsens.legacy import decode_mtdata, mtdata_length
from tpc_hw.drivers.xsens.messages import (
    BID_MASTER,
    MID,
    OUTPUTMODE_CALIB,
    OUTPUTMODE_ORIENT,
    OUTPUTMODE_STATUS,
    OUTPUTSETTINGS_CALIB_MAG_OFF,
    OUTPUTSETTINGS_TIMESTAMP_COUNTER,
    ack_of,
    describe_error,
)
from tpc_hw.drivers.xsens.mtdata2 import (
    MtData2,
    OutputConfig,
    decode_mtdata2,
    decode_output_config,
    encode_output_config,
)
from tpc_hw.drivers.xsens.orientation import orientation_enu
from tpc_hw.errors import DeviceFaultError, DeviceIOError, DeviceTimeoutError, ProtocolError

LEGACY_MODE = OUTPUTMODE_CALIB | OUTPUTMODE_ORIENT | OUTPUTMODE_STATUS
LEGACY_SETTINGS = OUTPUTSETTINGS_TIMESTAMP_COUNTER | OUTPUTSETTINGS_CALIB_MAG_OFF
ERROR_INVALIDMSG = 4
STF_WRAP = 1 << 32
"""SampleTimeFine is a uint32 of 10 kHz ticks: it wraps after about 4.97 days."""


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One sample of one MTi: quaternion wxyz (sensor -> ENU), acc m/s^2, gyro rad/s (sensor
    frame; ``None`` when the device was not configured to send them), packet counter, device
    time (s, from SampleTimeFine unwrapped past its 32-bit wrap; None if not sent), host ns,
    status (the status word, else the status byte, which is its low byte; None if neither)."""

    quat: tuple[float, ...] | None
    acc: tuple[float, ...] | None
    gyro: tuple[float, ...] | None
    counter: int
    t_device_s: float | None
    t_host_ns: int
    status: int | None


class MtiLink:
    """One MTi on one serial port."""

    def __init__(
        self,
        port: str,
        *,
        clock: Clock,
        baudrate: int = 115200,
        output_config: OutputConfig = (),
        timeout_s: float = 1.0,
        legacy_fallback: bool = True,
        name: str = "mti",
    ) -> None:
        self.port_name = port
        self.clock = clock
        self.baudrate = baudrate
        self.output_config = output_config
        self.timeout_s = timeout_s
        self.legacy_fallback = legacy_fallback
        self.name = name
        self.parser = XbusParser(bids=frozenset({BID_MASTER}))
        self.device_id: int | None = None
        self.product_code = ""
        self.legacy = False
        self.legacy_mode = (LEGACY_MODE, LEGACY_SETTINGS)
        self.acked_config: OutputConfig = ()
        self.latest: ImuSample | None = None
        self.samples = 0
        self.latest_other: MtData2 | None = None
        """The newest MTData2 without orientation (GNSS, barometer, ... at their own rates):
        kept here, never made into an :class:`ImuSample`."""
        self.other_messages = 0
        self.out_of_order = 0
        """Orientation messages dropped because their SampleTimeFine went backwards."""
        self._stf_last: int | None = None
        self._stf_wraps = 0
        self.decode_errors = 0
        self.device_errors: collections.deque[tuple[int, str]] = collections.deque(maxlen=32)
        self.unread_fault: DeviceFaultError | None = None
        self.io_error: DeviceIOError | None = None
        self._ser: serial.Serial | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._backlog: list[XbusMessage] = []

    # -- port --------------------------------------------------------------------------------
    def open(self) -> None:
        try:
            self._ser = serial.Serial(self.port_name, self.baudrate, timeout=0.02,
                                      write_timeout=self.timeout_s)
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceIOError(f"{self.name}: cannot open {self.port_name}: {exc}") from exc
        self.parser.reset()
        self.io_error = None
        self.unread_fault = None

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._ser is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self._ser.close()
            self._ser = None

    def _write(self, mid: int, data: bytes = b"") -> None:
        assert self._ser is not None
        try:
            self._ser.write(build_frame(mid, data))
        except (serial.SerialException, OSError) as exc:
            raise DeviceIOError(f"{self.name}: write to {self.port_name} failed: {exc}") from exc

    def _read_messages(self) -> list[XbusMessage]:
        assert self._ser is not None
        try:
            chunk = self._ser.read(max(1, self._ser.in_waiting))
        except (serial.SerialException, OSError, TypeError) as exc:
            raise DeviceIOError(f"{self.name}: read from {self.port_name} failed: {exc}") from exc
        return self.parser.feed(chunk) if chunk else []

    # -- request / acknowledge ---------------------------------------------------------------
    def request(self, mid: int, data: bytes = b"", *, timeout_s: float | None = None,
                retries: int = 3) -> bytes:
        """Send ``mid`` and return the data of its ack (MID + 1), resending up to ``retries``
        times (every handshake message is idempotent; a noisy line may eat the ack).

        Error (0x42) replies raise :class:`DeviceFaultError` with the code and its meaning
        (``.code``); no ack within the timeout raises :class:`DeviceTimeoutError`.
        """
        timeout = self.timeout_s if timeout_s is None else timeout_s
        want = ack_of(mid)
        for _ in range(max(1, retries)):
            self._write(mid, data)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                for msg in self._read_messages():
                    if msg.mid == want:
                        return msg.data
                    if msg.mid == MID.Error:
                        code, text = describe_error(msg.data)
                        err = DeviceFaultError(f"{self.name}: {MID(mid).name} refused: {text}")
                        err.code = code  # type: ignore[attr-defined]
                        raise err
                    if msg.mid == MID.WakeUp:
                        self._write(MID.WakeUpAck)
        raise DeviceTimeoutError(f"{self.name}: no ack to {MID(mid).name} on {self.port_name}")

    def _answer_wakeup(self, listen_s: float) -> bool:
        """Read for ``listen_s``; answer a WakeUp (device just powered up or reset) with
        WakeUpAck, which keeps it in Config. True if one was seen."""
        deadline = time.monotonic() + listen_s
        while time.monotonic() < deadline:
            for msg in self._read_messages():
                if msg.mid == MID.WakeUp:
                    self._write(MID.WakeUpAck)
                    return True
        return False

    def configure(self) -> None:
        """GoToConfig, identify, set the outputs (MTData2, else legacy), GoToMeasurement.

        A WakeUp already waiting (the device powered up just now) is answered first, so the
        WakeUpAck never arrives after GoToConfig."""
        self._answer_wakeup(listen_s=0.03)
        self.request(MID.GoToConfig, timeout_s=min(0.2, self.timeout_s), retries=15)
        did = self.request(MID.ReqDID)
        if len(did) not in (4, 8):
            raise ProtocolError(f"{self.name}: DeviceID of {len(did)} bytes")
        self.device_id = int.from_bytes(did, "big")
        self.product_code = self.request(MID.ReqProductCode).decode("ascii", "replace").strip()
        self.legacy = False
        try:
            ack = self.request(MID.SetOutputConfiguration, encode_output_config(self.output_config))
        except DeviceFaultError as exc:
            if getattr(exc, "code", None) != ERROR_INVALIDMSG or not self.legacy_fallback:
                raise
            self._configure_legacy()
        else:
            self.acked_config = decode_output_config(ack)
            asked = {d for d, _ in self.output_config}
            got = {d for d, _ in self.acked_config}
            if not asked <= got:
                missing = ", ".join(f"0x{d:04X}" for d in sorted(asked - got))
                raise DeviceFaultError(f"{self.name}: device did not accept outputs {missing}")
        self.request(MID.GoToMeasurement)

    def _configure_legacy(self) -> None:
        mode, settings = self.legacy_mode
        ack_mode = self.request(MID.SetOutputMode, struct.pack(">H", mode))
        ack_set = self.request(MID.SetOutputSettings, struct.pack(">I", settings))
        if ack_mode and struct.unpack(">H", ack_mode)[0] != mode:
            raise DeviceFaultError(f"{self.name}: legacy output mode not accepted")
        if ack_set and struct.unpack(">I", ack_set)[0] != settings:
            raise DeviceFaultError(f"{self.name}: legacy output settings not accepted")
        length = self.request(MID.ReqDataLength)
        if len(length) == 2 and struct.unpack(">H", length)[0] != mtdata_length(mode, settings):
            raise DeviceFaultError(f"{self.name}: legacy MTData length disagrees with settings")
        self.legacy = True

    # -- streaming ---------------------------------------------------------------------------
    def start_reader(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._rx_loop, name=f"{self.name}-rx", daemon=True)
        self._thread.start()

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msgs = self._read_messages()
            except DeviceIOError as exc:
                if not self._stop.is_set():
                    self.io_error = exc
                return
            for msg in msgs:
                self.handle(msg)

    def handle(self, msg: XbusMessage) -> None:
        """Process one message received while measuring.

        Only a message that carries orientation (quaternion, Euler angles or rotation matrix)
        becomes the ``latest`` sample; any other MTData2 (GNSS PVT, barometer, ... sent at their
        own rates, reference §3.1) is kept in ``latest_other``. A sample whose SampleTimeFine is
        older than the previous one (a retransmitted or misordered message) is dropped and
        counted in ``out_of_order``, so ``t_device_s`` never goes backwards."""
        mid = msg.mid
        now = self.clock.now_ns()
        if mid == MID.MTData2 or mid == MID.MTData:
            try:
                if mid == MID.MTData2:
                    d = decode_mtdata2(msg.data)
                    counter = d.packet_counter
                    stf = d.sample_time_fine
                    quat = orientation_enu(d)
                    status = d.status_word if d.status_word is not None else d.status_byte
                else:
                    mode, settings = self.legacy_mode
                    d = decode_mtdata(msg.data, mode, settings)
                    counter, stf, quat = d.sample_counter, None, d.quaternion
                    status = d.status_byte
            except ProtocolError:
                self.decode_errors += 1
                return
            if quat is None:
                if mid == MID.MTData2:
                    with self._lock:
                        self.latest_other = d  # type: ignore[assignment]
                        self.other_messages += 1
                return
            t_dev = None
            if stf is not None:
                last = self._stf_last
                if last is not None and stf < last:
                    if last - stf <= STF_WRAP // 2:
                        self.out_of_order += 1
                        return
                    self._stf_wraps += 1
                self._stf_last = stf
                t_dev = (stf + self._stf_wraps * STF_WRAP) * 1e-4
            sample = ImuSample(quat, d.acceleration, d.rate_of_turn,
                               self.samples if counter is None else counter, t_dev, now, status)
            with self._lock:
                self.latest = sample
                self.samples += 1
        elif mid == MID.Error:
            code, text = describe_error(msg.data)
            self.device_errors.append((code, text))
            self.unread_fault = DeviceFaultError(f"{self.name} ({self.port_name}): {text}")
        elif mid == MID.WakeUp:  # the device reset itself: it will measure with stored config
            self.device_errors.append((-1, "unexpected WakeUp (device reset)"))
