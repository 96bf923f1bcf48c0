"""``xsens.xbus``: three XSens MTi on three serial ports (upper arm, forearm, hand) as one
ImuArray.

Each port is an :class:`~tpc_hw.drivers.xsens.device.MtiLink` (pyserial + the sans-I/O Xbus
codec) with its own reader thread stamping samples with the injected clock. ``read()``
combines the newest sample of each into an :class:`~tpc_hw.samples.ImuFrame` and never
blocks: quaternions wxyz (sensor -> ENU, converted if a device reports NED/NWU), acc m/s^2 and
gyro rad/s in each sensor frame. The frame is WAITING_FOR_FIRST_READ (NaN) until every IMU has
sent a sample; an output a device does not send (acc or gyro left out of its configuration) is
NaN and makes the frame PARTIAL, never OK. Orientation sent as Euler angles or a rotation matrix
is converted to the quaternion; messages without orientation (GNSS, barometer) never replace a
sample; ``stamp.t_host_ns`` is the *oldest* of the three newest samples, so one silent
IMU makes the whole frame stale; ``stamp.t_device_s`` is the upper-arm SampleTimeFine (s).

A vanished port gives :class:`~tpc_hw.errors.DeviceIOError` (ERROR state); an Error (0x42)
message from a device gives :class:`~tpc_hw.errors.DeviceFaultError` naming the code and its
meaning (unless ``device_errors_fatal`` is false: then it is only recorded in
``device_errors``). ``recover()`` reopens and reconfigures every port. Human-arm angles and the
iCub mapping live in :mod:`tpc_hw.teleop`.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.drivers.xsens.device import MtiLink
from tpc_hw.drivers.xsens.mtdata2 import default_output_config
from tpc_hw.errors import DeviceError
from tpc_hw.interfaces import Device
from tpc_hw.kinds.imu import IMU
from tpc_hw.samples import IMU_SEGMENTS, ImuFrame, Stamp, Status


@dataclass(frozen=True)
class XsensXbusConfig:
    """Rig parameters of ``xsens.xbus``: one serial port per segment (order IMU_SEGMENTS)."""

    ports: tuple[str, str, str] = ("/dev/ttyUSB0", "/dev/ttyUSB1", "/dev/ttyUSB2")
    baudrate: int = ranged(115200, 9600, 4_000_000, "serial bit/s (MTi default 115200)")
    rate_hz: int = ranged(100, 1, 400, "orientation/acc/gyro output rate, Hz")
    configure: bool = True
    """Run the configuration handshake at open (False: use the devices' stored settings)."""
    legacy_fallback: bool = True
    """Configure legacy MTData when a device refuses SetOutputConfiguration (Error 0x04)."""
    timeout_s: float = ranged(1.0, 0.05, 30.0, "handshake reply timeout, s (wall clock)")
    device_errors_fatal: bool = True

    def __post_init__(self) -> None:
        if len(set(self.ports)) != len(self.ports):
            raise ValueError(f"ports must be distinct, got {self.ports}")


class XsensXbus(Device[ImuFrame]):
    """Three MTi devices as an ImuArray."""

    protocol: ClassVar[str] = "imu"
    config_class: ClassVar[type] = XsensXbusConfig

    def __init__(self, config: XsensXbusConfig | None = None, **kw: Any) -> None:
        super().__init__(config, **kw)
        self.links: list[MtiLink] = []

    def _make_links(self) -> list[MtiLink]:
        cfg: XsensXbusConfig = self.config
        out_cfg = default_output_config(cfg.rate_hz)
        return [
            MtiLink(port, clock=self.clock, baudrate=cfg.baudrate, output_config=out_cfg,
                    timeout_s=cfg.timeout_s, legacy_fallback=cfg.legacy_fallback,
                    name=f"{self.name}.{seg}")
            for seg, port in zip(IMU_SEGMENTS, cfg.ports, strict=True)
        ]

    @property
    def device_errors(self) -> list[tuple[str, int, str]]:
        """Every Error (0x42) seen: (segment, code, "NAME: meaning")."""
        return [(seg, c, t) for seg, link in zip(IMU_SEGMENTS, self.links, strict=False)
                for c, t in link.device_errors]

    def _connect(self) -> None:
        links = self._make_links()
        try:
            for link in links:
                link.open()
                if self.config.configure:
                    link.configure()
                link.start_reader()
        except DeviceError:
            for link in links:
                link.close()
            raise
        self.links = links

    def _disconnect(self) -> None:
        for link in self.links:
            with contextlib.suppress(DeviceError):
                link.close()

    def _on_open(self) -> None:
        self._connect()

    def _on_close(self) -> None:
        self._disconnect()

    def _on_recover(self) -> None:
        self._disconnect()
        self._connect()

    def _read(self) -> ImuFrame:
        for link in self.links:
            if link.io_error is not None:
                raise link.io_error
            if link.unread_fault is not None and self.config.device_errors_fatal:
                fault, link.unread_fault = link.unread_fault, None
                raise fault
        samples = [link.latest for link in self.links]
        if any(s is None for s in samples) or not samples:
            return IMU.waiting(self)

        def arr(values: list[Any], n: int) -> np.ndarray:
            return np.array([v if v is not None else (np.nan,) * n for v in values], dtype=float)

        quat = arr([s.quat for s in samples], 4)
        acc = arr([s.acc for s in samples], 3)
        gyro = arr([s.gyro for s in samples], 3)
        counter = np.array([s.counter for s in samples], dtype=np.int64)
        seq = sum(link.samples for link in self.links) - 1
        t_host = min(s.t_host_ns for s in samples)
        complete = not (np.isnan(quat).any() or np.isnan(acc).any() or np.isnan(gyro).any())
        status = Status.OK if complete else Status.PARTIAL
        return ImuFrame(Stamp(seq, t_host, samples[0].t_device_s, status), quat, acc, gyro,
                        counter)
