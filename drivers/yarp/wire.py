"""Sans-I/O YARP 3.x connection handshake and message framing (``tcp`` / ``fast_tcp``).

From robotology/yarp ``doc/yarp_protocol.dox`` and ``impl/TcpCarrier.cpp``, ``Protocol.cpp``,
``PortCommand.cpp`` (shared/reference/yarp_controlboard.md sections 3 and 8):

* Protocol specifier, 8 bytes: ``'Y' 'A' int32le(7777 + code) 'R' 'P'`` with the middle four
  bytes only partly used; code 3 = ``fast_tcp`` (no acks), 3 + 128 = ``tcp`` (acks).
* Then the sender's name: ``int32le len(name)+1``, name, ``\\0``. The server answers with 8
  bytes ``'Y' 'A' int32le(port) 'R' 'P'``.
* A message: ``'Y' 'A' int32le(10) 'R' 'P'``, the 10-byte index ``[nblocks, 1, 0xFF x8]``,
  ``nblocks`` int32le block lengths, int32le expected reply length, then the blocks (the
  receiver only needs their sum).
* The payload opens with an 8-byte port command ``int32le(n) '~' CH 0x00 0x01``: ``CH='d'``
  data with reply, ``'D'`` data without, ``'r'`` reverse the connection; ``CH=0`` means an
  ``n``-byte NUL-terminated command string follows (``"D 2035 0"``: data, envelope "2035 0").
* On ``tcp`` the receiver acknowledges each message with ``'Y' 'A' 0 0 0 0 'R' 'P'`` after
  the reply (if any); an RPC reply is a raw Bottle, without index.

:class:`MessageDecoder` turns a byte stream from a server into :class:`Message` objects and
resynchronises on the next ``"YA"`` after garbage, counting ProtocolErrors. A message whose
block lengths were corrupted upwards would swallow the messages after it, so a message header
(``YA 0A 00 00 00 RP``) found inside a message's claimed body marks that message corrupt and
decoding restarts there (a payload that contains those 8 bytes is the price, and is refused).
The decoder remembers how far it has searched an incomplete message, so every byte is searched
once whatever the chunking: decoding is linear in the input.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field

from tpc_hw.errors import ProtocolError

SPEC_TCP = 3 + 128
SPEC_FAST_TCP = 3
INDEX_LEN = 10
ACK = b"YA\x00\x00\x00\x00RP"
MAX_BLOCKS = 64
MAX_MESSAGE = 1 << 20
"""Bigger messages are refused (a controlboard state message is ~0.2-2 kB)."""
MAX_ERRORS_KEPT = 32
_I32 = struct.Struct("<i")


def protocol_header(code: int) -> bytes:
    return b"YA" + _I32.pack(7777 + code) + b"RP"


def handshake(carrier: str, sender: str) -> bytes:
    """Bytes a client sends to open a ``tcp`` or ``fast_tcp`` connection as ``sender``."""
    codes = {"tcp": SPEC_TCP, "fast_tcp": SPEC_FAST_TCP}
    if carrier not in codes:
        raise ValueError(f"carrier must be one of {sorted(codes)}, got {carrier!r}")
    name = sender.encode("ascii") + b"\0"
    return protocol_header(codes[carrier]) + _I32.pack(len(name)) + name


def parse_header(data: bytes) -> int:
    """The int32 inside an 8-byte ``YA....RP`` header; ProtocolError if it is not one."""
    if len(data) != 8 or data[:2] != b"YA" or data[6:] != b"RP":
        raise ProtocolError(f"yarp: expected a YA..RP header, got {data[:8]!r}")
    return _I32.unpack_from(data, 2)[0]


def port_command(ch: str) -> bytes:
    """The 8-byte port command block for ``ch`` in ``'d' 'D' 'r'``."""
    return b"\0\0\0\0~" + ch.encode("ascii") + b"\0\x01"


def encode_message(blocks: list[bytes], reply_len: int = 0) -> bytes:
    """One framed message carrying ``blocks`` (index, lengths, blocks)."""
    n = len(blocks)
    out = bytearray(b"YA" + _I32.pack(INDEX_LEN) + b"RP")
    out += bytes([n, 1]) + b"\xff" * 8
    for b in blocks:
        out += _I32.pack(len(b))
    out += _I32.pack(reply_len)
    for b in blocks:
        out += b
    return bytes(out)


def data_message(payload: bytes, reply: bool) -> bytes:
    return encode_message([port_command("d" if reply else "D"), payload])


REVERSE_MESSAGE = encode_message([port_command("r")])
_SIGNATURE = b"YA" + _I32.pack(INDEX_LEN) + b"RP"


@dataclass(frozen=True, slots=True)
class Message:
    """A received message: port command char, envelope text (may be ''), payload bytes."""

    command: str
    envelope: str
    payload: bytes


def split_payload(data: bytes) -> Message:
    """Split a message body into its port command and data; ProtocolError if malformed."""
    if len(data) < 8 or data[4:5] != b"~" or data[6:8] != b"\0\x01":
        raise ProtocolError("yarp: message does not start with a port command")
    ch = data[5]
    if ch != 0:
        return Message(chr(ch), "", data[8:])
    (n,) = _I32.unpack_from(data, 0)
    if n <= 0 or 8 + n > len(data):
        raise ProtocolError(f"yarp: bad port command string length {n}")
    text = data[8 : 8 + n].rstrip(b"\0").decode("latin-1")
    cmd, _, envelope = text.partition(" ")
    if not cmd:
        raise ProtocolError("yarp: empty port command string")
    return Message(cmd, envelope, data[8 + n :])


@dataclass
class MessageDecoder:
    """Stream of framed messages (and acks) in, :class:`Message` out; never raises on input."""

    errors: deque[ProtocolError] = field(default_factory=lambda: deque(maxlen=MAX_ERRORS_KEPT))
    n_errors: int = 0
    n_acks: int = 0
    _buf: bytearray = field(default_factory=bytearray)
    _checked: int = 0
    """Bytes of the incomplete message at the start of ``_buf`` already searched for a header."""

    def feed(self, data: bytes) -> list[Message]:
        self._buf += data
        buf = self._buf
        out: list[Message] = []
        pos = 0
        checked, self._checked = self._checked, 0
        while True:
            start = buf.find(b"YA", pos)
            if start < 0:
                keep = 1 if buf[-1:] == b"Y" else 0
                if len(buf) - keep > pos:
                    self._error(ProtocolError(f"yarp: {len(buf) - keep - pos} byte(s) of garbage"))
                pos = len(buf) - keep
                break
            if start > pos:
                self._error(ProtocolError(f"yarp: {start - pos} byte(s) of garbage"))
            pos = start
            if len(buf) - pos < 8:
                break
            try:
                n = parse_header(bytes(buf[pos : pos + 8]))
                if n == 0:
                    self.n_acks += 1
                    pos += 8
                    continue
                if n != INDEX_LEN:
                    raise ProtocolError(f"yarp: unexpected index length {n}")
                if len(buf) - pos < 8 + INDEX_LEN:
                    break
                nblocks = buf[pos + 8]
                if not 1 <= nblocks <= MAX_BLOCKS or buf[pos + 10 : pos + 18] != b"\xff" * 8:
                    raise ProtocolError(f"yarp: malformed index ({nblocks} blocks)")
                head = pos + 8 + INDEX_LEN
                need = head + 4 * nblocks + 4
                if len(buf) < need:
                    break
                lengths = struct.unpack_from(f"<{nblocks}i", buf, head)
                total = sum(lengths)
                if min(lengths) < 0 or total > MAX_MESSAGE:
                    raise ProtocolError(f"yarp: bad block lengths {lengths}")
                # search only what earlier feeds did not (a header may straddle the boundary)
                since = max(head, checked - len(_SIGNATURE) + 1) if pos == 0 else head
                checked = 0
                nxt = buf.find(_SIGNATURE, since, need + total)
                if nxt >= 0:  # a new message starts inside this one: its lengths are corrupt
                    raise ProtocolError("yarp: message cut short by the next header")
                if len(buf) < need + total:
                    self._checked = len(buf) - pos
                    break
                body = bytes(buf[need : need + total])
                msg = split_payload(body)
            except ProtocolError as exc:
                self._error(exc)
                pos += 1
                continue
            pos = need + total
            out.append(msg)
        del buf[:pos]
        return out

    def _error(self, exc: ProtocolError) -> None:
        self.n_errors += 1
        self.errors.append(exc)
