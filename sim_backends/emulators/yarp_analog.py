"""A YARP 3.x ``analogServer`` (``AnalogWrapper``) publishing one 6-axis FT sensor, in Python,
on 127.0.0.1 with ephemeral ports, registered on the emulated name server.

Written from the YARP 3.5.0 sources (``src/devices/AnalogWrapper/AnalogWrapper.cpp``: one
streaming port named exactly ``name``, e.g. ``/icub/right_arm/analog:o``, and ``<name>/rpc:i``;
every period, while the sensor is OK, a ``yarp::sig::Vector`` with a ``Stamp`` envelope) and
the wire notes of shared/reference/yarp_controlboard.md. Shares its name server, Bottle and
Vector bytes with :mod:`.yarp_controlboard` and its ports, handshake, stream message and knobs
with :mod:`.yarp_port` (the emulator side), nothing with ``tpc_hw.drivers.yarp``.

* Streaming port: to every client that sent the reverse command ``r`` over a ``fast_tcp`` or
  ``tcp`` connection, a message ``[port command "D <count> <time>", Vector(values)]``.
  :attr:`AnalogServer.values` (Fx Fy Fz Tx Ty Tz by default) is what the next message carries.
* RPC port: ``[iana] [calb]`` answers the int 0 (fakeAnalogSensor's "not implemented" success),
  anything else ``[fail]`` (``AnalogServerHandler``).
* Test knobs: :meth:`freeze` (the sensor not OK: nothing is published), :meth:`drop_clients`,
  ``envelope`` False (no envelope string: ``D`` command byte only).
"""

from __future__ import annotations

import threading

from ._periodic import run_periodic
from .yarp_controlboard import NameServer, V, Voc, YarpEmulator, bget, bput, vector_bytes
from .yarp_port import Conn, YarpPorts, stream_message

IANA, CALB = (int.from_bytes(s.encode(), "little") for s in ("iana", "calb"))


class AnalogServer(YarpPorts):
    """One analogServer port pair ``name`` + ``name/rpc:i`` on ``name_server``."""

    def __init__(self, name_server: NameServer, name: str = "/icubSim/right_arm/analog:o",
                 period_s: float = 0.01, values: list[float] | None = None) -> None:
        self.name, self.period_s = name, period_s
        self.values: list[float] = list(values) if values is not None else [0.0] * 6
        self.count = 0
        self.envelope = True
        self.rpc_calls = 0
        self._open_ports(name_server, name, {"": "analog", "rpc:i": "analog-rpc"})
        self._thread = threading.Thread(target=run_periodic, name="yarp-emu-analog", daemon=True,
                                        args=(self._stop, period_s, self._tick))
        self._thread.start()

    def set_values(self, values: list[float]) -> None:
        with self._lock:
            self.values = [float(v) for v in values]

    def _on_message(self, conn: Conn, ch: int, body: bytes) -> None:
        if ch == ord("d"):
            self.rpc_calls += 1
            cmd, _ = bget(body)
            ok = len(cmd) >= 2 and cmd[0] == IANA and cmd[1] == CALB
            self._reply(conn, bput([0] if ok else [Voc(V["fail"])]))

    # -- publishing ---------------------------------------------------------------------------
    def _tick(self) -> None:
        with self._lock:
            if self.frozen or not self._readers:
                return
            self.count += 1
            msg = stream_message(self.count, vector_bytes(self.values), self.envelope)
            readers = list(self._readers)
        self._publish(msg, readers)


class YarpAnalogEmulator(YarpEmulator):
    """A name server plus one analogServer (``server``); context manager. ``host``/``port``:
    the name server."""

    def __init__(self, name: str = "/icubSim/right_arm/analog:o", **kw: object) -> None:
        self.name_server = NameServer()
        self.server = self.board = AnalogServer(self.name_server, name, **kw)  # type: ignore[arg-type]
        self.host, self.port = self.name_server.host, self.name_server.port
