"""``icub.yarp_ft``: the iCub upper-arm 6-axis FT sensor, read from its YARP ``analogServer``.

Where and what the robot publishes (YARP 3.5 and the iCub sources):

* The arm FT sensor is wrapped by ``analogServer`` (YARP's ``AnalogWrapper``,
  ``src/devices/AnalogWrapper/AnalogWrapper.cpp`` in robotology/yarp 3.5.0): its ``name``
  parameter is the full streaming port, "like /robotName/deviceId/sensorType:o" (the device's
  own error text), ``/icub/right_arm/analog:o`` on the iCub (robotology/icub-main's
  wholeBodyDynamics docs: ``yarp connect /icub/right_arm/analog:o
  /wholeBodyDynamics/right_arm/FT:i``; robotology-playground sensors-calib-inertial
  ``yarpPortNameRules.m``: arm FT sensors on ``/<robot>/<part>/analog:o``; ``/icubSim/...`` in
  simulation). An RPC port ``<name>/rpc:i`` sits beside it.
* Every ``period`` ms (``AnalogWrapper::run``), when the sensor reads ``AS_OK``, it writes a
  ``yarp::sig::Vector`` (a Bottle list specialised to float64: tag 266, count, doubles) with
  the envelope of a ``yarp::os::Stamp`` (``"count time"``, time in s, sender's clock). No
  message is written while the sensor is not OK, so a silent port means a faulty sensor.
* The six values are Fx Fy Fz (N) and Tx Ty Tz (N·m) in the sensor frame (the same wrapper's
  ROS mapping puts ``data[0..2]`` into ``wrench.force`` and ``data[3..5]`` into
  ``wrench.torque``); the frame is the URDF's ``r_arm_ft`` (:mod:`tpc_hw.kinds.force_torque`).

The driver reads the port by reversing its own connection (:class:`ReverseReader`, no port of
ours is registered), checks each message (a float64 vector of ``vector_size`` values, of which
``first``..``first + 5`` are the wrench) and counts the others in ``layout_errors``; a message
with a non-finite value gives a PARTIAL sample. ``t_device_s`` is the envelope time (``None``
when the envelope is missing). The offset (:meth:`IcubYarpFt.calibrate_offset`) is measured and
subtracted on this host: the strain boards' own calibration RPC is left alone.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.drivers.threads import start_thread, stop_threads
from tpc_hw.drivers.yarp import bottle, nameserver
from tpc_hw.drivers.yarp.client import ReverseReader
from tpc_hw.drivers.yarp.wire import Message
from tpc_hw.errors import (
    DeviceError,
    DeviceTimeoutError,
    ProtocolError,
)
from tpc_hw.interfaces import Device
from tpc_hw.kinds.force_torque import FT, FT_FRAMES, OffsetWrench, WrenchFrame
from tpc_hw.samples import Stamp, Status

READ_POLL_S = 0.05


@dataclass(frozen=True)
class IcubYarpFtConfig:
    """Where the sensor's ``analogServer`` publishes and how its vector is laid out.

    Checks raise ValueError naming the field, which the rig parser turns into a ConfigError
    carrying the rig file and the ``devices.NAME`` key."""

    name_server: str = "127.0.0.1:10000"
    """``host:port`` of the robot's yarpserver (never discovered by multicast)."""
    port: str = "/icub/right_arm/analog:o"
    """The analogServer's streaming port (``/icubSim/right_arm/analog:o`` in simulation)."""
    side: Literal["right", "left"] = "right"
    vector_size: int = ranged(6, 1, 4096, "values per message (6 for one FT sensor)")
    first: int = ranged(0, 0, 4090, "index of Fx in the vector")
    client_name: str = "/tpc_hw/ft"
    timeout_s: float = ranged(1.0, 0.05, 30.0, "connect timeout, s")

    def __post_init__(self) -> None:
        host, _, port = self.name_server.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"name_server: expected 'host:port', got {self.name_server!r}")
        if not self.port.startswith("/") or " " in self.port:
            raise ValueError(f"port: a YARP port name starts with '/', got {self.port!r}")
        if self.first + 6 > self.vector_size:
            raise ValueError(f"first: first={self.first} + 6 values exceed vector_size="
                             f"{self.vector_size}")


class IcubYarpFt(OffsetWrench, Device[WrenchFrame]):
    """Backend ``icub.yarp_ft`` (see the module docstring)."""

    protocol = "ft"
    config_class = IcubYarpFtConfig

    def __init__(self, config: Any = None, *, clock: Any = None, name: str = "", seed: int = 0):
        super().__init__(config, clock=clock, name=name, seed=seed)
        self._frame = FT_FRAMES[self.config.side]
        self._reader: ReverseReader | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._io_error: DeviceError | None = None
        self._sample_lock = threading.Lock()
        self._raw: np.ndarray | None = None
        self._raw_stamp: Stamp | None = None
        self._offset = np.zeros(6)
        self._cal: list[np.ndarray] | None = None
        self.messages = 0
        self.layout_errors = 0
        self.last_vector: list[float] = []
        """The newest message's values as received (all of them, before any check)."""
        self.last_envelope = ""
        """The newest message's envelope text (``"count time"`` from a YARP Stamp)."""

    # -- lifecycle ----------------------------------------------------------------------------
    def _on_open(self) -> None:
        cfg: IcubYarpFtConfig = self.config
        host, _, port = cfg.name_server.rpartition(":")
        contact = nameserver.query(host, int(port), cfg.port, cfg.timeout_s)
        self._reader = ReverseReader(contact.host, contact.port, cfg.client_name, cfg.timeout_s)
        self._reader.settimeout(READ_POLL_S)
        self._io_error = None
        with self._sample_lock:
            self._raw = None
            self._raw_stamp = None
        self._thread = start_thread(self._stop, self._read_loop, f"{self.name}-ft")

    def _on_close(self) -> None:
        stop_threads(self._stop, [self._thread])
        self._thread = None
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def _on_recover(self) -> None:
        self._on_close()
        self._on_open()

    # -- stream -------------------------------------------------------------------------------
    def _messages(self) -> Iterator[Message]:
        """The messages of the stream until close; a broken connection is kept for read()."""
        reader = self._reader
        while reader is not None and not self._stop.is_set():
            try:
                yield from reader.receive()
            except DeviceError as exc:
                if not self._stop.is_set():
                    self._io_error = exc
                return

    def _read_loop(self) -> None:
        cfg: IcubYarpFtConfig = self.config
        for msg in self._messages():
            self.last_envelope = msg.envelope
            try:
                values = bottle.decode(msg.payload)
            except ProtocolError:
                values = []
            self.last_vector = list(values)
            if isinstance(values, bottle.Float64Vector) and len(values) == cfg.vector_size:
                self._on_vector(np.array(values[cfg.first:cfg.first + 6]), msg.envelope)
            else:  # not a float64 Vector of the configured size: never a wrench
                self.layout_errors += 1

    def _on_vector(self, w: np.ndarray, envelope: str) -> None:
        t_host = self.clock.now_ns()
        seq, t_dev = self.messages, None
        with contextlib.suppress(ValueError, IndexError):
            seq = int(envelope.split()[0])
        with contextlib.suppress(ValueError, IndexError):
            t = float(envelope.split()[1])
            t_dev = t if math.isfinite(t) and t > 0 else None
        status = Status.OK if np.all(np.isfinite(w)) else Status.PARTIAL
        with self._sample_lock:
            self.messages += 1
            self._raw = w
            self._raw_stamp = Stamp(seq, t_host, t_dev, status)
            if self._cal is not None and status is Status.OK:
                self._cal.append(w)

    def _read(self) -> WrenchFrame:
        if self._io_error is not None:
            raise self._io_error
        with self._sample_lock:
            raw, stamp = self._raw, self._raw_stamp
        if raw is None or stamp is None:
            return FT.waiting(self)
        w = raw - self._offset
        return WrenchFrame(stamp, w[:3].copy(), w[3:].copy(), self._frame)

    # -- offset -------------------------------------------------------------------------------
    def calibrate_offset(self, duration_s: float = 1.0) -> np.ndarray:
        """Mean raw wrench of the OK messages received during ``duration_s`` (arm still and
        untouched) becomes the offset; DeviceTimeoutError (old offset kept) if none came."""
        with self._lock:
            self._check_calibration(duration_s)
        with self._sample_lock:
            self._cal = []
        try:
            self.clock.sleep_until(self.clock.now_ns() + round(duration_s * 1e9))
        finally:
            with self._sample_lock:
                samples, self._cal = self._cal, None
        if self._io_error is not None:
            raise self._io_error
        if not samples:
            raise DeviceTimeoutError(f"{self.name}: no OK message on {self.config.port} in "
                                     f"{duration_s} s; offset unchanged")
        self._offset = np.mean(samples, axis=0)
        return self._offset.copy()
