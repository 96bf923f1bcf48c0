"""MCAP recorder of tpc-hw streams; a file cut by ``kill -9`` stays a valid MCAP file.

Why MCAP: it is the robotics convention (Foxglove, ROS 2 bags), self-describing (schemas and
channels are in the file), appendable record by record, and readable by stock tools; the
``mcap`` library writes and reads it.

Crash safety (a *rolling tail*): messages go into uncompressed chunks; every ``flush_s``
(default 0.25 s) a background thread closes the chunk and writes it **together with** a minimal
end of file (``DataEnd``, a ``Footer`` with no summary, the magic) in one ``pwrite`` at the end
of the data written so far; the next flush overwrites that tail with the next chunk and a new
tail. So at every instant between two flushes the file on disk is a complete MCAP file that the
stock reader (``mcap.reader.make_reader(f).iter_messages()``) reads to its last chunk, and a
``kill -9`` loses at most the last ``flush_s`` of messages (the chunk being built). The file is
fsynced every ``fsync_s`` (default 1 s): a power cut loses at most that. :meth:`Recorder.close`
writes the full summary (chunk indexes, statistics) and footer. The ``mcap`` library writes
the records; this module only decides where they land (``_RollingTailFile``), which the library
does not do.

Layout: one channel per stream key ``tpc/<rig>/<device>/<state|cmd>``, message encoding
``json``: ``{"codec": base64}`` of exactly the :mod:`tpc_hw.transport.codec` bytes (recorded and
live payloads are the same, replay is exact), channel metadata ``codec: tpc-hw-codec/1``; one
``jsonschema`` schema per sample type, its description the codec layout. Beside each, the
Foxglove channels of :mod:`tpc_hw.recording.foxglove` (typed JSON, arm link transforms, hand
pose; the URDF attached; at most ``view_hz`` per state stream) so that Foxglove opens the file;
loop streams via :meth:`Recorder.record_loop_event`. Files of older versions (message encoding
``tpc-hw-codec/1``, raw bytes) still read.
``log_time`` is the recorder's clock (ns; wall clock for live recordings, the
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

from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import CompressionType, Writer

from tpc_hw import __version__
from tpc_hw.errors import TpcHwError
from tpc_hw.recording import foxglove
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


MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecordingError(TpcHwError):
    """The recording file cannot be written or read."""


def _open_tail() -> bytes:
    """DataEnd + Footer (no summary) + magic: what makes a file cut after a chunk valid."""
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return b.end() + MCAP_MAGIC


OPEN_TAIL = _open_tail()


class _RollingTailFile:
    """The stream the mcap ``Writer`` writes to: bytes are held until :meth:`commit`, which
    writes them plus ``tail`` with one ``pwrite`` where the previous tail began."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.committed = 0
        self._pending = bytearray()
        self._tail_written = b""

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._pending += data
        return len(data)

    def tell(self) -> int:
        return self.committed + len(self._pending)

    def flush(self) -> None:
        self.commit(OPEN_TAIL)

    def commit(self, tail: bytes) -> None:
        if not self._pending and tail == self._tail_written:
            return
        data = memoryview(bytes(self._pending) + tail)
        offset = self.committed
        while data:
            n = os.pwrite(self.fd, data, offset)
            data, offset = data[n:], offset + n
        self.committed += len(self._pending)
        self._pending.clear()
        self._tail_written = tail
        if not tail:
            os.ftruncate(self.fd, self.committed)

    def close(self) -> None:
        pass


class Recorder:
    """Append codec payloads of any streams to an MCAP file; thread-safe."""

    def __init__(self, path: str | Path, *, flush_s: float = 0.25, fsync_s: float = 1.0,
                 metadata: dict[str, str] | None = None,
                 view_hz: float = foxglove.VIEW_HZ) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError as exc:
            raise RecordingError(f"{self.path}: exists; refusing to overwrite a recording") from exc
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create: {exc.strerror}") from exc
        self._file = _RollingTailFile(self._fd)
        # chunks are closed by time (flush), the size bound only caps memory between flushes
        self._writer = Writer(self._file, use_chunking=True, chunk_size=4 << 20,  # type: ignore[arg-type]
                              compression=CompressionType.NONE)
        self._writer.start(PROFILE, f"tpc-hw {__version__}")
        if metadata:
            self._writer.add_metadata("tpc-hw", {str(k): str(v) for k, v in metadata.items()})
        self._file.flush()  # a valid (empty) MCAP file from the start
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._fox = foxglove.FoxgloveStreams(view_hz)  # Foxglove channels, <= view_hz each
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
            name, data = foxglove.raw_schema(type_name, text)
            sid = self._writer.register_schema(name, foxglove.SCHEMA_ENCODING, data)
            self._schemas[type_name] = sid
        meta = {"type": type_name, "codec": MESSAGE_ENCODING}
        try:
            rig, device, stream = keys.parse_stream_key(topic)
            meta.update(rig=rig, device=device, stream=stream)
        except TpcHwError:
            pass
        cid = self._writer.register_channel(topic, foxglove.MESSAGE_ENCODING, sid, meta)
        self._channels[topic] = cid
        return cid

    def _json_channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._writer.register_schema(schema, foxglove.SCHEMA_ENCODING,
                                                   foxglove.schema_bytes(schema))
                self._schemas[schema] = sid
            cid = self._writer.register_channel(topic, foxglove.MESSAGE_ENCODING, sid, {})
            self._channels[topic] = cid
        return cid

    def record_loop_event(self, rig: str, event: str, t_ns: int,
                          log_time_ns: int | None = None, **fields: Any) -> None:
        """Record one loop-stream message (``event`` in ``foxglove.LOOP_EVENTS``: prediction,
        delta, correction, hold, timing) on ``tpc/<rig>/loop/<event>``; ``t_ns`` is the loop
        clock, fields as in :func:`tpc_hw.recording.foxglove.loop_event`."""
        data = foxglove.dumps(foxglove.loop_event(event, t_ns, **fields))
        topic = foxglove.LOOP_TOPIC.format(rig=keys.check_name(rig, "rig name"), event=event)
        self._write_json(topic, f"tpc_hw.loop.{event}", data, t_ns, log_time_ns)

    def record_policy_path(self, rig: str, t_ns: int, poses: Any,
                           log_time_ns: int | None = None) -> None:
        """Record a pose path (N, 7) ``[x, y, z, qw, qx, qy, qz]`` in ``root_link`` (e.g. the GMR
        mean) as ``foxglove.PosesInFrame`` on ``tpc/<rig>/loop/path``."""
        data = foxglove.dumps(foxglove.poses_in_frame(t_ns, poses))
        topic = foxglove.LOOP_TOPIC.format(rig=keys.check_name(rig, "rig name"), event="path")
        self._write_json(topic, "foxglove.PosesInFrame", data, t_ns, log_time_ns)

    def _write_json(self, topic: str, schema: str, data: bytes, t_ns: int,
                    log_time_ns: int | None) -> None:
        t_log = time.time_ns() if log_time_ns is None else int(log_time_ns)
        with self._lock:
            if self._closed:
                raise RecordingError(f"{self.path}: recorder is closed")
            cid = self._json_channel(topic, schema)
            self._writer.add_message(cid, log_time=t_log, data=data, publish_time=max(0, t_ns),
                                     sequence=self.counts.get(topic, 0) % (1 << 32))
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self._dirty = True

    def write_payload(self, topic: str, payload: bytes, log_time_ns: int | None = None) -> bool:
        """Record a codec payload as received; a payload that does not decode is counted and
        dropped (a recording holds only valid messages). True if written."""
        try:
            msg = codec.decode(payload)
        except codec.CodecError as exc:
            self.rejected.add(exc)
            log.warning("%s: not recorded: %s", topic, exc)
            return False
        return self._write(topic, msg, bytes(payload), log_time_ns)

    def write_sample(self, topic: str, sample: Any, log_time_ns: int | None = None) -> None:
        """Record a sample (or ArmCommand/Fault) object."""
        self._write(topic, sample, codec.encode(sample), log_time_ns)

    def _write(self, topic: str, msg: Any, payload: bytes, log_time_ns: int | None) -> bool:
        t_log = time.time_ns() if log_time_ns is None else int(log_time_ns)
        stamp = msg.stamp
        t_pub, seq = max(0, int(stamp.t_host_ns)), int(stamp.seq) % (1 << 32)
        with self._lock:
            if self._closed:
                raise RecordingError(f"{self.path}: recorder is closed")
            try:
                fox = self._fox.convert(topic, msg)
            except (ValueError, TypeError) as exc:  # the exact channel still gets the sample
                log.warning("%s: no Foxglove channels for this sample: %s", topic, exc)
                fox = []
            cid = self._channel(topic, type(msg).__name__)
            self._writer.add_message(cid, log_time=t_log, data=foxglove.raw_message(payload),
                                     publish_time=t_pub, sequence=seq)
            for f_topic, schema, data in fox:
                self._writer.add_message(self._json_channel(f_topic, schema), log_time=t_log,
                                         data=data, publish_time=t_pub, sequence=seq)
            for name, media, data in self._fox.take_attachments():
                self._writer.add_attachment(t_log, t_log, name, media, data)
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self._dirty = True
        return True

    def flush(self, fsync: bool = False) -> None:
        with self._lock:
            if self._closed:
                return
            self._writer.flush()  # closes the chunk; the stream commits it with an open tail
            if fsync:
                os.fsync(self._fd)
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
            try:
                self._writer.finish()
                self._file.commit(b"")  # the summary and footer replace the open tail
                os.fsync(self._fd)
            finally:
                os.close(self._fd)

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
