"""Read tpc-hw MCAP recordings, including files cut short by a crash.

The file is read record by record with ``mcap``'s stream reader (no summary needed); a torn
last record (an older file cut mid-write) ends the iteration quietly and sets ``truncated``, as
does the open tail of a recording that was never closed (a footer without summary: the
recorder was killed; see :mod:`tpc_hw.recording.writer`). Payloads of the codec channels (raw,
or base64 in JSON since the Foxglove channels) are decoded with the transport codec; a payload
that does not decode is counted, not raised. The Foxglove channels beside them are skipped here
(read them with any MCAP/JSON tool).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from tpc_hw.recording import foxglove
from tpc_hw.recording.writer import MESSAGE_ENCODING, RecordingError
from tpc_hw.transport import codec

MAGIC = b"\x89MCAP0\r\n"


def _is_codec_channel(ch: Channel) -> bool:
    """A channel of codec payloads: raw bytes (older files) or ``{"codec": base64}`` JSON."""
    return ch.message_encoding == MESSAGE_ENCODING or (
        ch.message_encoding == foxglove.MESSAGE_ENCODING
        and ch.metadata.get("codec") == MESSAGE_ENCODING)


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    log_time_ns: int
    publish_time_ns: int
    message: Any
    """The decoded sample, ArmCommand or Fault."""


class RecordingReader:
    """Iterate the messages of a recording, optionally only some topics."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(f"{self.path}: no such recording")
        self.truncated = False
        self.rejected = codec.RejectCounter()
        self.metadata: dict[str, str] = {}

    def messages(self, topics: set[str] | None = None) -> Iterator[RecordedMessage]:
        channels: dict[int, Channel] = {}
        self.truncated = False
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise RecordingError(f"{self.path}: not an MCAP file (bad magic)")
            f.seek(0)
            try:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Footer) and rec.summary_start == 0:
                        self.truncated = True  # the recorder's open tail: never closed
                    elif isinstance(rec, Metadata):
                        self.metadata.update(rec.metadata)
                    elif isinstance(rec, Message):
                        ch = channels.get(rec.channel_id)
                        if ch is None or not _is_codec_channel(ch):
                            continue
                        if topics is not None and ch.topic not in topics:
                            continue
                        try:
                            data = rec.data
                            if ch.message_encoding != MESSAGE_ENCODING:
                                data = foxglove.raw_payload(data)
                            msg = codec.decode(data)
                        except (codec.CodecError, ValueError) as exc:
                            self.rejected.add(exc)
                            continue
                        yield RecordedMessage(ch.topic, rec.log_time, rec.publish_time, msg)
            except (McapError, struct.error, EOFError, ValueError):
                self.truncated = True

    def topics(self) -> dict[str, int]:
        """Topic -> message count (reads the whole file)."""
        out: dict[str, int] = {}
        for m in self.messages():
            out[m.topic] = out.get(m.topic, 0) + 1
        return out
