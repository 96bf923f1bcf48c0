"""A YARP 3.x name server and controlboard (``controlBoard_nws_yarp`` + ``fakeMotionControl``
behaviour) in Python, on 127.0.0.1 with ephemeral ports.

Written from shared/reference/yarp_controlboard.md (sections 2-8, 11), not from the driver's
codec: this module has its own Bottle and framing code and shares nothing with
``tpc_hw.drivers.yarp`` (the point is that the two check each other).

* :class:`NameServer`: port ``/root``; answers the legacy ``NAME_SERVER query /p`` form (reply
  lines, ``*** end of message``, close) and ``register``/``unregister`` from the board itself.
* :class:`ControlBoard`: ports ``<prefix>/rpc:i`` (``tcp``: reply Bottle then ack),
  ``<prefix>/command:i`` (``PortablePair<Bottle, Vector>``: ``vmo``/``vmos``/``vmog``/``poss``/
  ``dpo``/``dpos``/``dpog``) and ``<prefix>/state:o`` (Vector of positions, degrees, envelope
  ``"D count time"``, to every reader that sent the reverse command ``r``).
  Joint physics like the fake: a velocity reference decays to zero 0.1 s after the last
  refresh (``VELOCITY_WATCHDOG``), position commands are reached instantly, positions are clipped
  to the joint limits. ``limits_fail=True`` answers ``[fail]`` to ``get llim`` as 3.5.0's fake.
* Fault knobs for tests: :meth:`ControlBoard.freeze` (stop publishing), :meth:`drop_clients`
  (close every client connection, as a crashed or restarted peer), ``rpc_delay_s``.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

from .yarp_port import ACK, Bad, Conn, Listener, YarpPorts, stream_message

VELOCITY_WATCHDOG_S = 0.1


def _v(s: str) -> int:
    return int.from_bytes(s.encode().ljust(4, b"\0"), "little")


V = {name: _v(name) for name in (
    "set", "get", "is", "ok", "fail", "axes", "enc", "encs", "esps", "pos", "poss", "vmo", "vmos",
    "vmog", "dpo", "dpos", "dpog", "llim", "vlim", "icmd", "cmod", "cmds", "cmog", "vel", "posd",
    "idl", "hwfa", "prot", "tsta", "stos")}


class Voc(int):
    """Marks an int that travels as a vocab (tag 9)."""


# -- a small independent Bottle codec -------------------------------------------------------------
def bput(items: list, out: bytearray | None = None, top: bool = True) -> bytes:
    out = bytearray() if out is None else out
    if top:
        out += struct.pack("<i", 256)
    out += struct.pack("<i", len(items))
    for x in items:
        if isinstance(x, Voc):
            out += struct.pack("<iI", 9, x)
        elif isinstance(x, int):
            out += struct.pack("<ii", 1, x)
        elif isinstance(x, float):
            out += struct.pack("<id", 10, x)
        elif isinstance(x, str):
            b = x.encode()
            out += struct.pack("<ii", 4, len(b)) + b
        elif isinstance(x, list):
            out += struct.pack("<i", 256)
            bput(x, out, top=False)
        else:
            raise TypeError(type(x))
    return bytes(out)


def vector_bytes(values: list[float]) -> bytes:
    return struct.pack(f"<ii{len(values)}d", 256 + 10, len(values), *values)


def bget(buf: bytes, pos: int = 0, sub: int | None = None) -> tuple[list, int]:
    """Parse a list whose tag was already read as 256+sub (or read it when sub is None)."""
    if sub is None:
        (tag,) = struct.unpack_from("<i", buf, pos)
        pos += 4
        if not tag & 256:
            raise Bad("not a list")
        sub = tag & 255
    (n,) = struct.unpack_from("<i", buf, pos)
    pos += 4
    if n < 0 or n > 100000:
        raise Bad("count")
    out: list = []
    for _ in range(n):
        if sub:
            tag = sub
        else:
            (tag,) = struct.unpack_from("<i", buf, pos)
            pos += 4
        if tag in (1, 9):
            (x,) = struct.unpack_from("<i" if tag == 1 else "<I", buf, pos)
            out.append(Voc(x) if tag == 9 else x)
            pos += 4
        elif tag == 10:
            out.append(struct.unpack_from("<d", buf, pos)[0])
            pos += 8
        elif tag == 17:
            out.append(struct.unpack_from("<q", buf, pos)[0])
            pos += 8
        elif tag in (4, 12):
            (ln,) = struct.unpack_from("<i", buf, pos)
            raw = buf[pos + 4 : pos + 4 + ln]
            out.append(raw.rstrip(b"\0").decode() if tag == 4 else raw)
            pos += 4 + ln
        elif tag & 256:
            sublist, pos = bget(buf, pos, tag & 255)
            out.append(sublist)
        else:
            raise Bad(f"tag {tag}")
    return out, pos


# -- servers --------------------------------------------------------------------------------------
class NameServer:
    """``/root`` on 127.0.0.1:<ephemeral>."""

    def __init__(self) -> None:
        self.registry: dict[str, tuple[str, int, str]] = {}
        self._listener = Listener(self._serve, "root")
        self.host, self.port = "127.0.0.1", self._listener.port
        self.queries = 0

    def register(self, name: str, port: int, carrier: str = "tcp") -> None:
        self.registry[name] = ("127.0.0.1", port, carrier)

    def unregister(self, name: str) -> None:
        self.registry.pop(name, None)

    def _serve(self, conn: socket.socket) -> None:
        data = b""
        while b"\n" not in data and len(data) < 4096:
            part = conn.recv(1024)
            if not part:
                return
            data += part
        words = data.split(b"\n", 1)[0].decode("latin-1").split()
        lines = []
        if len(words) == 3 and words[0] == "NAME_SERVER" and words[1] == "query":
            self.queries += 1
            entry = self.registry.get(words[2])
            if entry is not None:
                host, port, carrier = entry
                lines.append(f"registration name {words[2]} ip {host} port {port} type {carrier}")
        lines.append("*** end of message")
        conn.sendall(("\n".join(lines) + "\n").encode())

    def close(self) -> None:
        self._listener.close()


class ControlBoard(YarpPorts):
    """An emulated controlboard of ``axes`` joints registered under ``prefix``."""

    def __init__(self, name_server: NameServer, prefix: str = "/icubSim/right_arm",
                 axes: int = 16, period_s: float = 0.01, limits_fail: bool = False,
                 q0_deg: list[float] | None = None) -> None:
        self.axes, self.period_s = axes, period_s
        self.limits_fail = limits_fail
        self.q = list(q0_deg) if q0_deg else [0.0] * axes
        self.qmin = [-180.0] * axes
        self.qmax = [180.0] * axes
        self.vmax = [50.0] * axes
        for j, (lo, hi) in enumerate([(-95, 10), (0, 160.8), (-37, 80), (15.5, 106), (-60, 60),
                                      (-80, 25), (-20, 25)][:axes]):
            self.qmin[j], self.qmax[j] = float(lo), float(hi)
            self.q[j] = min(max(self.q[j], lo), hi)
        self.modes = [V["pos"]] * axes
        self.faulted: set[int] = set()
        self.vref = [0.0] * axes
        self.vstamp = [0.0] * axes
        self.count = 0
        self.rpc_delay_s = 0.0
        self.stream_commands = 0
        self.rejected = 0
        self.rpc_calls = 0
        self._open_ports(name_server, prefix, {"rpc:i": "rpc", "command:i": "command",
                                               "state:o": "state"})
        self._t_last = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="yarp-emu-board", daemon=True)
        self._thread.start()

    # -- connections --------------------------------------------------------------------------
    def _on_message(self, conn: Conn, ch: int, body: bytes) -> None:
        if ch == ord("d"):
            cmd, _ = bget(body)
            if self.rpc_delay_s:
                time.sleep(self.rpc_delay_s)
            self._reply(conn, bput(self._rpc(cmd)))
        elif ch == ord("D"):
            self._stream(body)
            if conn.acks:
                with conn.lock:
                    conn.sock.sendall(ACK)

    # -- RPC ----------------------------------------------------------------------------------
    def _stamp(self, values: list) -> list:
        self.count += 1
        return [Voc(V["is"]), *values, Voc(V["tsta"]), self.count, time.time(), Voc(V["ok"])]

    def _rpc(self, cmd: list) -> list:
        self.rpc_calls += 1
        fail = [Voc(V["fail"])]
        try:
            with self._lock:
                return self._rpc_locked(cmd) or fail
        except (IndexError, TypeError, ValueError):
            return fail

    def _rpc_locked(self, cmd: list) -> list | None:
        n = self.axes
        op, what = cmd[0], cmd[1]
        if what == V["prot"]:
            return [Voc(V["prot"]), 1, 9, 0, Voc(V["ok"])]
        if what == V["icmd"]:
            sub = cmd[2]
            if op == V["get"] and sub == V["cmds"]:
                return self._stamp([Voc(V["cmds"]), [Voc(m) for m in self.modes]])
            if op == V["get"] and sub == V["cmod"]:
                return self._stamp([cmd[3], Voc(self.modes[cmd[3]])])
            if op == V["set"] and sub == V["cmod"]:
                self._set_mode(cmd[3], cmd[4])
                return [Voc(V["ok"])]
            if op == V["set"] and sub == V["cmds"] and len(cmd[3]) == n:
                for j, m in enumerate(cmd[3]):
                    self._set_mode(j, m)
                return [Voc(V["ok"])]
            if op == V["set"] and sub == V["cmog"] and len(cmd[4]) == cmd[3] == len(cmd[5]):
                for j, m in zip(cmd[4], cmd[5], strict=True):
                    self._set_mode(j, m)
                return [Voc(V["ok"])]
            return None
        if op == V["get"]:
            if what == V["axes"]:
                return self._stamp([cmd[1], n])
            if what == V["encs"]:
                return self._stamp([cmd[1], list(self.q)])
            if what == V["enc"]:
                return self._stamp([cmd[1], self.q[cmd[2]]])
            if what == V["vmos"]:
                return self._stamp([cmd[1], list(self.vref)])
            if what == V["llim"]:
                if self.limits_fail:
                    return None
                j = cmd[2]
                return self._stamp([cmd[1], self.qmin[j], self.qmax[j]])
            if what == V["vlim"]:
                return self._stamp([cmd[1], 0.0, self.vmax[cmd[2]]])
            return None
        if op == V["set"]:
            if what == V["pos"] and self.modes[cmd[2]] == V["pos"]:
                self._move_to(cmd[2], float(cmd[3]))
                return [Voc(V["ok"])]
            if what == V["poss"] and len(cmd[2]) == n:
                for j, q in enumerate(cmd[2]):
                    if self.modes[j] == V["pos"]:
                        self._move_to(j, float(q))
                return [Voc(V["ok"])]
            if what == V["vmos"] and len(cmd[2]) == n:
                for j, v in enumerate(cmd[2]):
                    self._velocity(j, float(v))
                return [Voc(V["ok"])]
            if what == V["stos"]:
                self.vref = [0.0] * n
                return [Voc(V["ok"])]
        return None

    def hw_fault(self, j: int) -> None:
        """Joint ``j`` goes to ``[hwfa]`` and stays there (mode changes are ignored)."""
        with self._lock:
            self.faulted.add(j)
            self.modes[j] = V["hwfa"]
            self.vref[j] = 0.0

    def _set_mode(self, j: int, mode: int) -> None:
        if mode not in (V["pos"], V["vel"], V["posd"], V["idl"]):
            raise ValueError(mode)
        if j in self.faulted:
            return  # like a real board: the request is taken, the joint stays faulted
        self.modes[j] = int(mode)
        self.vref[j] = 0.0

    def _move_to(self, j: int, q: float) -> None:
        self.q[j] = min(max(q, self.qmin[j]), self.qmax[j])

    def _velocity(self, j: int, v: float) -> None:
        if self.modes[j] != V["vel"]:
            self.rejected += 1
            return
        self.vref[j] = max(-self.vmax[j], min(self.vmax[j], v))
        self.vstamp[j] = time.monotonic()

    # -- streaming ----------------------------------------------------------------------------
    def _stream(self, body: bytes) -> None:
        tag, two = struct.unpack_from("<ii", body, 0)
        if tag != 256 or two != 2:
            raise Bad("not a PortablePair")
        head, pos = bget(body, 8)
        vtag, vn = struct.unpack_from("<ii", body, pos)
        if vtag != 266 or vn > self.axes:
            self.rejected += 1
            return
        vals = list(struct.unpack_from(f"<{vn}d", body, pos + 8))
        with self._lock:
            self.stream_commands += 1
            kind = head[0]
            if kind in (V["vmo"], V["dpo"]):
                joints = [head[1]]
            elif kind in (V["vmos"], V["poss"], V["dpos"]):
                if vn != self.axes:
                    self.rejected += 1
                    return
                joints = list(range(self.axes))
            elif kind in (V["vmog"], V["dpog"]):
                joints = list(head[2])
                if head[1] != len(joints) or len(joints) != vn:
                    self.rejected += 1
                    return
            else:
                self.rejected += 1
                return
            for j, x in zip(joints, vals, strict=False):
                if kind in (V["vmo"], V["vmos"], V["vmog"]):
                    self._velocity(j, x)
                elif kind == V["poss"]:
                    if self.modes[j] == V["pos"]:
                        self._move_to(j, x)
                    else:
                        self.rejected += 1
                elif self.modes[j] == V["posd"]:
                    self._move_to(j, x)
                else:
                    self.rejected += 1

    # -- physics and publishing ---------------------------------------------------------------
    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()
            now = time.monotonic()
            with self._lock:
                dt, self._t_last = now - self._t_last, now
                for j in range(self.axes):
                    if self.modes[j] != V["vel"]:
                        continue
                    if now - self.vstamp[j] > VELOCITY_WATCHDOG_S:
                        self.vref[j] = 0.0
                    self._move_to(j, self.q[j] + self.vref[j] * dt)
                if self.frozen:
                    continue
                self.count += 1
                msg = stream_message(self.count, vector_bytes(self.q))
                readers = list(self._readers)
            self._publish(msg, readers)


class YarpEmulator:
    """A name server plus one controlboard; context manager. ``host``/``port``: the name server."""

    def __init__(self, prefix: str = "/icubSim/right_arm", axes: int = 16, **board_kw: object):
        self.name_server = NameServer()
        self.board = ControlBoard(self.name_server, prefix, axes, **board_kw)  # type: ignore[arg-type]
        self.host, self.port = self.name_server.host, self.name_server.port

    def close(self) -> None:
        self.board.close()
        self.name_server.close()

    def __enter__(self) -> YarpEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
