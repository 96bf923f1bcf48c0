"""A YARP 3.x ``analogServer`` (``AnalogWrapper``) publishing one 6-axis FT sensor, in Python,
on 127.0.0.1 with ephemeral ports, registered on the emulated name server.

Written from the YARP 3.5.0 sources (``src/devices/AnalogWrapper/AnalogWrapper.cpp``: one
streaming port named exactly ``name``, e.g. ``/icub/right_arm/analog:o``, and ``<name>/rpc:i``;
every period, while the sensor is OK, a ``yarp::sig::Vector`` with a ``Stamp`` envelope) and
the wire notes of shared/reference/yarp_controlboard.md. Shares its name server, listener and
Vector bytes with :mod:`.yarp_controlboard` (the emulator side), nothing with
``tpc_hw.drivers.yarp``.

* Streaming port: to every client that sent the reverse command ``r`` over a ``fast_tcp`` or
  ``tcp`` connection, a message ``[port command "D <count> <time>", Vector(values)]``.
  :attr:`AnalogServer.values` (Fx Fy Fz Tx Ty Tz by default) is what the next message carries.
* RPC port: ``[iana] [calb]`` answers the int 0 (fakeAnalogSensor's "not implemented" success),
  anything else ``[fail]`` (``AnalogServerHandler``).
* Test knobs: :meth:`freeze` (the sensor not OK: nothing is published), :meth:`drop_clients`,
  ``envelope`` False (no envelope string: ``D`` command byte only).
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time

from ._periodic import run_periodic
from .yarp_controlboard import (
    NameServer,
    V,
    Voc,
    YarpEmulator,
    _Listener,
    _recvn,
    bget,
    bput,
    vector_bytes,
)

_HDR_TCP = 7777 + 3 + 128
_HDR_FAST = 7777 + 3
IANA, CALB = (int.from_bytes(s.encode(), "little") for s in ("iana", "calb"))


class AnalogServer:
    """One analogServer port pair ``name`` + ``name/rpc:i`` on ``name_server``."""

    def __init__(self, name_server: NameServer, name: str = "/icubSim/right_arm/analog:o",
                 period_s: float = 0.01, values: list[float] | None = None) -> None:
        self.ns, self.name, self.period_s = name_server, name, period_s
        self.values: list[float] = list(values) if values is not None else [0.0] * 6
        self.count = 0
        self.frozen = False
        self.envelope = True
        self.rpc_calls = 0
        self._readers: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._stream = _Listener(self._serve, "analog")
        self._rpc = _Listener(self._serve, "analog-rpc")
        name_server.register(name, self._stream.port)
        name_server.register(f"{name}/rpc:i", self._rpc.port)
        self._thread = threading.Thread(target=run_periodic, name="yarp-emu-analog", daemon=True,
                                        args=(self._stop, period_s, self._tick))
        self._thread.start()

    # -- knobs --------------------------------------------------------------------------------
    def set_values(self, values: list[float]) -> None:
        with self._lock:
            self.values = [float(v) for v in values]

    def freeze(self) -> None:
        self.frozen = True

    def unfreeze(self) -> None:
        self.frozen = False

    def drop_clients(self) -> None:
        with self._lock:
            self._readers.clear()
        self._stream.drop_all()
        self._rpc.drop_all()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        for n in (self.name, f"{self.name}/rpc:i"):
            self.ns.unregister(n)
        self._stream.close()
        self._rpc.close()

    # -- connections --------------------------------------------------------------------------
    def _serve(self, sock: socket.socket) -> None:
        spec = _recvn(sock, 8)
        if spec[:2] != b"YA" or spec[6:] != b"RP":
            return
        code = struct.unpack_from("<i", spec, 2)[0]
        if code not in (_HDR_TCP, _HDR_FAST):
            return
        (n,) = struct.unpack("<i", _recvn(sock, 4))
        _recvn(sock, n)
        sock.sendall(b"YA" + struct.pack("<i", sock.getsockname()[1]) + b"RP")
        acks = code == _HDR_TCP
        while not self._stop.is_set():
            head = _recvn(sock, 8)
            if head[:2] != b"YA" or head[6:] != b"RP":
                return
            if struct.unpack_from("<i", head, 2)[0] != 10:
                continue
            index = _recvn(sock, 10)
            lengths = struct.unpack(f"<{index[0]}i", _recvn(sock, 4 * index[0]))
            _recvn(sock, 4)
            payload = _recvn(sock, sum(lengths))
            ch = payload[5]
            if ch == ord("r"):
                with self._lock:
                    self._readers.append(sock)
                sock.settimeout(1.0)
                while not self._stop.is_set():
                    try:
                        if not sock.recv(64):
                            return
                    except TimeoutError:
                        continue
                return
            if ch == ord("d"):
                self.rpc_calls += 1
                cmd, _ = bget(payload[8:])
                ok = len(cmd) >= 2 and cmd[0] == IANA and cmd[1] == CALB
                reply = bput([0] if ok else [Voc(V["fail"])])
                sock.sendall(reply + (b"YA\0\0\0\0RP" if acks else b""))

    # -- publishing ---------------------------------------------------------------------------
    def _message(self) -> bytes:
        self.count += 1
        if self.envelope:
            env = f"D {self.count} {time.time():.6f}".encode() + b"\0"
            block1 = struct.pack("<i", len(env)) + b"~\0\0\x01" + env
        else:
            block1 = b"\0\0\0\0~D\0\x01"
        block2 = vector_bytes(self.values)
        return (b"YA" + struct.pack("<i", 10) + b"RP" + bytes([2, 1]) + b"\xff" * 8
                + struct.pack("<iii", len(block1), len(block2), 0) + block1 + block2)

    def _tick(self) -> None:
        with self._lock:
            if self.frozen or not self._readers:
                return
            msg = self._message()
            readers = list(self._readers)
        for r in readers:
            try:
                r.sendall(msg)
            except OSError:
                with self._lock, contextlib.suppress(ValueError):
                    self._readers.remove(r)


class YarpAnalogEmulator(YarpEmulator):
    """A name server plus one analogServer (``server``); context manager. ``host``/``port``:
    the name server."""

    def __init__(self, name: str = "/icubSim/right_arm/analog:o", **kw: object) -> None:
        self.name_server = NameServer()
        self.server = self.board = AnalogServer(self.name_server, name, **kw)  # type: ignore[arg-type]
        self.host, self.port = self.name_server.host, self.name_server.port
