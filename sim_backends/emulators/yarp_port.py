"""The YARP port side every emulated YARP device shares: a listener per port, the connection
handshake, the message loop, reverse (stream) readers, the stream message, the test knobs.

Written from shared/reference/yarp_controlboard.md (sections 2-4: ``YA<code>RP`` carrier headers
for ``tcp`` 7777+3+128 (acknowledged) and ``fast_tcp`` 7777+3, the sender-name block, the
``YA 10 RP`` data header with its block index; command ``r`` reverses a connection into a
stream reader, ``d`` carries a Bottle that expects a reply, ``D`` one that does not). By hand:
no library speaks the YARP wire, and the emulators must share nothing with the driver's codec
(``tpc_hw.drivers.yarp``) so that the two check each other.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from ._periodic import Freezable

HDR_TCP = 7777 + 3 + 128
HDR_FAST = 7777 + 3
ACK = b"YA\0\0\0\0RP"


class Bad(Exception):
    """A malformed message: the connection is dropped."""


class Listener:
    """A TCP listener on 127.0.0.1 (ephemeral port) with one thread per connection."""

    def __init__(self, handler, name: str) -> None:  # noqa: ANN001 - callable(conn)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self._handler = handler
        self._stop = threading.Event()
        self.conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._accept, name=f"yarp-emu-{name}", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except (TimeoutError, OSError):
                continue
            conn.settimeout(None)
            with self._lock:
                self.conns.add(conn)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            self._handler(conn)
        except (OSError, Bad, struct.error, ValueError):
            pass
        finally:
            self.drop(conn)

    def drop(self, conn: socket.socket) -> None:
        with self._lock:
            self.conns.discard(conn)
        with contextlib.suppress(OSError):
            conn.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            conn.close()

    def drop_all(self) -> None:
        with self._lock:
            conns = list(self.conns)
        for c in conns:
            self.drop(c)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()
        self.drop_all()


def recvn(conn: socket.socket, n: int) -> bytes:
    buf = bytearray()  # appended in place: linear however the bytes arrive
    while len(buf) < n:
        part = conn.recv(n - len(buf))
        if not part:
            raise OSError("closed")
        buf += part
    return bytes(buf)



@dataclass
class Conn:
    """One client connection: ``acks`` for ``tcp`` (each message acknowledged), ``lock``
    serialising writes to it."""

    sock: socket.socket
    acks: bool
    lock: threading.Lock = field(default_factory=threading.Lock)


def stream_message(count: int, vector: bytes, envelope: bool = True, t: float | None = None
                   ) -> bytes:
    """One streamed message: the port command ``D`` with a ``Stamp`` envelope ``"count time"``
    (``envelope``; time in s, wall clock unless ``t``) or none, then the ``vector`` bytes."""
    if envelope:
        env = f"D {count} {time.time() if t is None else t:.6f}".encode() + b"\0"
        block1 = struct.pack("<i", len(env)) + b"~\0\0\x01" + env
    else:
        block1 = b"\0\0\0\0~D\0\x01"
    return (b"YA" + struct.pack("<i", 10) + b"RP" + bytes([2, 1]) + b"\xff" * 8
            + struct.pack("<iii", len(block1), len(vector), 0) + block1 + vector)


def handshake(sock: socket.socket) -> Conn | None:
    """Read a client's carrier header and name and answer; the connection, or None when it is
    not a ``tcp``/``fast_tcp`` YARP connection."""
    spec = recvn(sock, 8)
    if spec[:2] != b"YA" or spec[6:] != b"RP":
        return None
    code = struct.unpack_from("<i", spec, 2)[0]
    if code not in (HDR_TCP, HDR_FAST):
        return None
    (n,) = struct.unpack("<i", recvn(sock, 4))
    recvn(sock, n)  # the sender's name
    sock.sendall(b"YA" + struct.pack("<i", sock.getsockname()[1]) + b"RP")
    return Conn(sock, acks=code == HDR_TCP)


def messages(sock: socket.socket, stop: threading.Event) -> Iterator[tuple[int, bytes]]:
    """``(command byte, Bottle bytes)`` of each data message until ``stop`` or a bad header
    (acks of a ``tcp`` reader are skipped)."""
    while not stop.is_set():
        head = recvn(sock, 8)
        if head[:2] != b"YA" or head[6:] != b"RP":
            return
        if struct.unpack_from("<i", head, 2)[0] != 10:
            continue  # an ack from a tcp reader
        index = recvn(sock, 10)
        lengths = struct.unpack(f"<{index[0]}i", recvn(sock, 4 * index[0]))
        recvn(sock, 4)  # expected reply length
        payload = recvn(sock, sum(lengths))
        yield payload[5], payload[8:]


class YarpPorts(Freezable):
    """Base of an emulated YARP device: its ports (one :class:`Listener` each, registered on the
    name server under their full names), its stream readers and the test knobs
    (:meth:`freeze`, :meth:`drop_clients`). A subclass calls :meth:`_open_ports`, starts its
    ``_thread``, answers :meth:`_on_message` and sends its stream with :meth:`_publish`."""

    ns: Any
    prefix: str
    _thread: threading.Thread
    _readers: list[Conn]
    _lock: threading.Lock
    _stop: threading.Event
    _ports: dict[str, Listener]

    def _open_ports(self, name_server: Any, prefix: str, ports: dict[str, str]) -> None:
        """``ports``: port suffix -> listener thread label; the port is ``prefix/suffix``
        (``prefix`` itself for the suffix ``""``)."""
        self.ns, self.prefix = name_server, prefix
        self._readers = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ports = {name: Listener(self._serve_port, label) for name, label in ports.items()}
        for suffix, lst in self._ports.items():
            name_server.register(self.port_name(suffix), lst.port)

    def port_name(self, suffix: str) -> str:
        return f"{self.prefix}/{suffix}" if suffix else self.prefix

    # -- test knobs ---------------------------------------------------------------------------
    def drop_clients(self) -> None:
        with self._lock:
            self._readers.clear()
        for lst in self._ports.values():
            lst.drop_all()

    def close(self) -> None:
        """Stop the device's thread (``_thread``), unregister and close its ports."""
        self._stop.set()
        self._thread.join(1.0)
        for suffix, lst in self._ports.items():
            self.ns.unregister(self.port_name(suffix))
            lst.close()

    # -- connections --------------------------------------------------------------------------
    def _serve_port(self, sock: socket.socket) -> None:
        conn = handshake(sock)
        if conn is None:
            return
        for ch, body in messages(sock, self._stop):
            if ch == ord("r"):
                self._reverse(conn)
                return
            self._on_message(conn, ch, body)

    def _on_message(self, conn: Conn, ch: int, body: bytes) -> None:
        """A ``d`` (reply expected: :meth:`_reply`) or ``D`` message on a connection."""

    def _reply(self, conn: Conn, reply: bytes) -> None:
        with conn.lock:
            conn.sock.sendall(reply + (ACK if conn.acks else b""))

    def _reverse(self, conn: Conn) -> None:
        """The connection now carries the stream to its client; wait for it to close."""
        conn.sock.settimeout(1.0)  # also bounds sendall to a reader that stopped reading
        with self._lock:
            self._readers.append(conn)
        while not self._stop.is_set():
            try:
                if not conn.sock.recv(64):  # acks of a tcp reader, or the close
                    return
            except TimeoutError:
                continue

    def _publish(self, msg: bytes, readers: list[Conn]) -> None:
        """Send ``msg`` to ``readers`` (taken under the lock), dropping those that fail."""
        for r in readers:
            try:
                with r.lock:
                    r.sock.sendall(msg)
            except OSError:
                with self._lock, contextlib.suppress(ValueError):
                    self._readers.remove(r)
