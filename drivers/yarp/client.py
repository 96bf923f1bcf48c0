"""YARP ports over blocking sockets: an RPC client, a streaming writer and a reverse reader.

The thin I/O layer around :mod:`.wire` and :mod:`.bottle`. None of these registers a port of
its own or listens: RPC is a request/reply on one outgoing ``tcp`` connection; a stream is
written on an outgoing ``fast_tcp`` connection with port command ``D``; a stream is read by
connecting to the output port and sending the reverse command ``r``, after which the server
pushes its messages down that same connection (yarpmin.c does the same). Every socket has a
timeout; every failure is a :class:`~tpc_hw.errors.DeviceError`.
"""

from __future__ import annotations

import contextlib
import socket
import threading

from tpc_hw.drivers.yarp import bottle, wire
from tpc_hw.errors import DeviceError, DeviceIOError, DeviceTimeoutError, ProtocolError

RECV_CHUNK = 65536


def _connect(host: str, port: int, carrier: str, sender: str, timeout_s: float) -> socket.socket:
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as exc:
        raise DeviceIOError(
            f"yarp: cannot connect to {host}:{port}: {exc.strerror or exc}") from exc
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.sendall(wire.handshake(carrier, sender))
        wire.parse_header(_recv_exact(sock, 8))
    except BaseException:
        sock.close()
        raise
    return sock


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    try:
        while len(buf) < n:
            data = sock.recv(n - len(buf))
            if not data:
                raise DeviceIOError("yarp: peer closed the connection")
            buf += data
    except TimeoutError as exc:
        raise DeviceTimeoutError("yarp: no answer from the peer in time") from exc
    except OSError as exc:
        raise DeviceIOError(f"yarp: connection failed: {exc.strerror or exc}") from exc
    return bytes(buf)


class RpcClient:
    """Request/reply with one YARP RPC port (e.g. ``/icub/right_arm/rpc:i``), thread-safe."""

    def __init__(self, host: str, port: int, sender: str = "/tpc_hw/rpc", timeout_s: float = 1.0):
        self._sock = _connect(host, port, "tcp", sender, timeout_s)
        self._lock = threading.Lock()
        self._buf = bytearray()
        self._broken: DeviceError | None = None

    def call(self, command: list) -> list:
        """Send ``command`` (a Bottle as a list) and return the reply Bottle.

        After any failure (timeout, closed peer, malformed reply) the connection is closed for
        good, since a late reply would be taken for the answer to the next call: every later
        call raises DeviceIOError; open a new client.
        """
        msg = wire.data_message(bottle.encode(command), reply=True)
        with self._lock:
            if self._broken is not None:
                raise DeviceIOError(f"yarp rpc: connection closed after an earlier failure "
                                    f"({self._broken})")
            try:
                try:
                    self._sock.sendall(msg)
                except OSError as exc:
                    raise DeviceIOError(f"yarp rpc: send failed: {exc.strerror or exc}") from exc
                reply = self._read_bottle()
                ack = self._take(8)
                if wire.parse_header(ack) != 0:
                    raise ProtocolError(f"yarp rpc: expected an ack after the reply, got {ack!r}")
            except DeviceError as exc:
                self._broken = exc
                self.close()
                raise
            return reply

    def _take(self, n: int) -> bytes:
        while len(self._buf) < n:
            self._buf += self._recv_some()
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _recv_some(self) -> bytes:
        try:
            data = self._sock.recv(RECV_CHUNK)
        except TimeoutError as exc:
            raise DeviceTimeoutError("yarp rpc: no reply in time") from exc
        except OSError as exc:
            raise DeviceIOError(f"yarp rpc: connection failed: {exc.strerror or exc}") from exc
        if not data:
            raise DeviceIOError("yarp rpc: peer closed the connection")
        return data

    def _read_bottle(self) -> list:
        need = 0
        while True:
            if len(self._buf) < need:  # not enough yet to get past where the last try stopped
                self._buf += self._recv_some()
                continue
            try:
                items, end = bottle.decode_prefix(bytes(self._buf))
            except bottle.Incomplete as exc:
                need = max(exc.need, len(self._buf) + 1)
                continue
            del self._buf[:end]
            return items

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()


class StreamWriter:
    """Writes messages without reply to an input port (e.g. ``/command:i``), thread-safe."""

    def __init__(self, host: str, port: int, sender: str = "/tpc_hw/cmd", timeout_s: float = 1.0):
        self._sock = _connect(host, port, "fast_tcp", sender, timeout_s)
        self._lock = threading.Lock()
        self.sent = 0

    def write(self, payload: bytes) -> None:
        msg = wire.data_message(payload, reply=False)
        with self._lock:
            try:
                self._sock.sendall(msg)
            except TimeoutError as exc:
                raise DeviceTimeoutError(
                    "yarp stream: peer does not read (send timed out)") from exc
            except OSError as exc:
                raise DeviceIOError(f"yarp stream: send failed: {exc.strerror or exc}") from exc
            self.sent += 1

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()


class ReverseReader:
    """Reads an output port (e.g. ``/state:o``) by reversing our own connection."""

    def __init__(self, host: str, port: int, sender: str = "/tpc_hw/state",
                 timeout_s: float = 1.0):
        self._sock = _connect(host, port, "fast_tcp", sender, timeout_s)
        try:
            self._sock.sendall(wire.REVERSE_MESSAGE)
        except OSError as exc:
            self._sock.close()
            raise DeviceIOError(f"yarp reader: reverse failed: {exc.strerror or exc}") from exc
        self.decoder = wire.MessageDecoder()

    def settimeout(self, timeout_s: float) -> None:
        self._sock.settimeout(timeout_s)

    def receive(self) -> list[wire.Message]:
        """Wait (up to the socket timeout) for data; the messages completed by it, maybe none.

        DeviceIOError when the peer closed or the connection failed.
        """
        try:
            data = self._sock.recv(RECV_CHUNK)
        except TimeoutError:
            return []
        except OSError as exc:
            raise DeviceIOError(f"yarp reader: connection failed: {exc.strerror or exc}") from exc
        if not data:
            raise DeviceIOError("yarp reader: the output port closed the connection")
        return self.decoder.feed(data)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            self._sock.close()
