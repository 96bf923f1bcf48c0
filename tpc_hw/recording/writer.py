"""MCAP recorder of tpc-hw streams, flushed so that a crash loses at most ``flush_s``.

Why MCAP: it is the robotics convention (Foxglove, ROS 2 bags), self-describing (schemas and
channels are in the file), appendable record by record, and readable by stock tools; the
``mcap`` library writes and reads it. Messages are written **unchunked and uncompressed**: each
record goes to the file as it arrives, and a background thread flushes the file to the kernel
every ``flush_s`` (default 0.25 s) and fsyncs it every ``fsync_s`` (default 1 s). A ``kill -9``
therefore loses at most the last ``flush_s`` of data; a power cut at most ``fsync_s``. A file
cut short has no summary, and :mod:`tpc_hw.recording.reader` reads it up to the last whole
record.

Layout: one channel per stream key ``tpc/<rig>/<device>/<state|cmd>``; message encoding
``tpc-hw-codec/1`` (the payload is exactly the :mod:`tpc_hw.transport.codec` bytes, so recorded
and live payloads are the same); one schema per sample type, its data a text description of the
codec layout. ``log_time`` is the recorder's clock (ns; wall clock for live recordings, the
injected clock for in-process ones), ``publish_time`` the sample's ``t_host_ns``, ``sequence``
its ``seq`` (mod 2**32).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from tpc_hw import __version__
from tpc_hw.errors import TpcHwError
from tpc_hw.transport import codec, keys

log = logging.getLogger("tpc_hw.recording.writer")

PROFILE = "tpc-hw"
MESSAGE_ENCODING = "tpc-hw-codec/1"
SCHEMA_ENCODING = "tpc-hw-codec-text"
SCHEMA_TEXT = {
    "TouchFrame": "header; du f8[p] px; dv f8[p] px; contact bool[p]; pads str[p]",
    "SkinFrame": "header; raw u1[n]; pressure f8[n]; taxel_ids i4[n,3]; valid bool[n]",
    "ImuFrame": "header; quat f8[s,4] wxyz; acc f8[s,3] m/s^2; gyro f8[s,3] rad/s; "
                "counter i8[s]; segments str[s]",
    "JointState": "header; q f8[j] rad; dq f8[j] rad/s; names str[j]",
    "ArmCommand": "header; kind str; values f8[j] (rad/s or rad)",
    "AcceptedCommand": "header; kind str; values f8[j] (rad/s or rad); client str; session str",
    "Fault": "header; error str; message str",
}
HEADER_TEXT = "header <4sBBHqqdB3x>: magic TPCH, version, type, nfields, seq, t_host_ns, " \
              "t_device_s (NaN: none), status; arrays <BB dims..I> raw little-endian"


class RecordingError(TpcHwError):
    """The recording file cannot be written or read."""


class Recorder:
    """Append codec payloads of any streams to an MCAP file; thread-safe."""

    def __init__(self, path: str | Path, *, flush_s: float = 0.25, fsync_s: float = 1.0,
                 metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.path, "xb")  # noqa: SIM115 (closed in close())
        except FileExistsError as exc:
            raise RecordingError(f"{self.path}: exists; refusing to overwrite a recording") from exc
        self._writer = Writer(self._file, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(PROFILE, f"tpc-hw {__version__}")
        if metadata:
            self._writer.add_metadata("tpc-hw", {str(k): str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.rejected = codec.RejectCounter()
        self.flush_s, self.fsync_s = flush_s, fsync_s
        self._dirty = False
        self._closed = False
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
        self._flusher.start()

    def _channel(self, topic: str, type_name: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        sid = self._schemas.get(type_name)
        if sid is None:
            text = f"{HEADER_TEXT}\n{type_name}: {SCHEMA_TEXT[type_name]}\n"
            sid = self._writer.register_schema(f"tpc_hw.{type_name}", SCHEMA_ENCODING,
                                               text.encode())
            self._schemas[type_name] = sid
        meta = {"type": type_name}
        try:
            rig, device, stream = keys.parse_stream_key(topic)
            meta.update(rig=rig, device=device, stream=stream)
        except TpcHwError:
            pass
        cid = self._writer.register_channel(topic, MESSAGE_ENCODING, sid, meta)
        self._channels[topic] = cid
        return cid

    def write_payload(self, topic: str, payload: bytes, log_time_ns: int | None = None) -> bool:
        """Record a codec payload as received; a payload that does not decode is counted and
        dropped (a recording holds only valid messages). True if written."""
        try:
            msg = codec.decode(payload)
        except codec.CodecError as exc:
            self.rejected.add(exc)
            log.warning("%s: not recorded: %s", topic, exc)
            return False
        return self._write(topic, type(msg).__name__, bytes(payload), msg.stamp,
                           log_time_ns)

    def write_sample(self, topic: str, sample: Any, log_time_ns: int | None = None) -> None:
        """Record a sample (or ArmCommand/Fault) object."""
        self._write(topic, type(sample).__name__, codec.encode(sample), sample.stamp, log_time_ns)

    def _write(self, topic: str, type_name: str, payload: bytes, stamp: Any,
               log_time_ns: int | None) -> bool:
        t_log = time.time_ns() if log_time_ns is None else int(log_time_ns)
        with self._lock:
            if self._closed:
                raise RecordingError(f"{self.path}: recorder is closed")
            cid = self._channel(topic, type_name)
            self._writer.add_message(cid, log_time=t_log, data=payload,
                                     publish_time=max(0, int(stamp.t_host_ns)),
                                     sequence=int(stamp.seq) % (1 << 32))
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self._dirty = True
        return True

    def flush(self, fsync: bool = False) -> None:
        with self._lock:
            if self._closed:
                return
            self._file.flush()
            if fsync:
                os.fsync(self._file.fileno())
            self._dirty = False

    def _flush_loop(self) -> None:
        last_sync = time.monotonic()
        while not self._stop.wait(self.flush_s):
            now = time.monotonic()
            sync = now - last_sync >= self.fsync_s
            try:
                self.flush(fsync=sync)
            except (OSError, ValueError) as exc:
                log.error("%s: flush failed: %s", self.path, exc)
            if sync:
                last_sync = now

    def close(self) -> None:
        """Write the MCAP summary and footer, fsync and close. Idempotent."""
        self._stop.set()
        self._flusher.join(timeout=2.0)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class StreamRecorder:
    """Record every ``state`` and ``cmd`` stream of a rig from a zenoh session."""

    def __init__(self, session: Any, rig: str, recorder: Recorder) -> None:
        self.recorder = recorder
        self._subs = [session.declare_subscriber(f"tpc/{keys.check_name(rig, 'rig name')}/*/{s}",
                                                 self._on_sample)
                      for s in ("state", "cmd", "cmd_accepted")]

    def _on_sample(self, sample: Any) -> None:
        with contextlib.suppress(RecordingError):  # closed while a sample was in flight
            self.recorder.write_payload(str(sample.key_expr), sample.payload.to_bytes())

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception as exc:  # the session may already be closed
                log.debug("undeclare: %s", exc)
        self._subs = []
