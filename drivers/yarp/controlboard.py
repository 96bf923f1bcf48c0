"""``icub.yarp``: one iCub arm (joints 0..6 of the 16-joint arm board) over YARP 3.x.

Talks to ``<prefix>/rpc:i``, ``/command:i`` and ``/state:o`` of a ``controlBoard_nws_yarp`` (or
``controlboardwrapper2``) server the way ``remote_controlboard`` does, through the pure-Python
client of this package (shared/reference/yarp_controlboard.md):

* open: name-server queries, ``[get] [prot]`` (must be 1.9.x, YARP 3), ``[get] [axes]``,
  ``[get] [llim] j`` and ``[get] [vlim] j`` for j in 0..6. When the peer answers ``[fail]`` (as
  3.5.0's fakeMotionControl does for ``llim``) the defaults of the configured ``model``
  (:meth:`tpc_hw.robot.models.RobotModel.default_limits`) are used; ``limits.sources`` says which.
  Velocity limits are the smaller of the peer's, the model's and ``dq_cap_rad_s``.
* encoders: a reverse (``r``) reader of ``/state:o`` (degrees -> rad); ``dq`` is the finite
  difference over ``velocity_window_s`` on the envelope time (the host time when the peer
  stamps 0). The first OK sample needs two state messages.
* commands: ``send_velocity`` streams ``[vmog] 7 (0..6)`` + ``(deg/s)`` on ``/command:i`` after
  switching the seven joints to ``[vel]`` (``[set] [icmd] [cmog]``, read back with
  ``[get] [icmd] [cmds]``: a joint left in ``[hwfa]``/``[idl]`` is a DeviceFaultError);
  ``send_position`` streams ``[dpog]`` in ``[posd]`` mode. Hand joints 7..15 are never
  commanded.
* the driver's own watchdog thread re-sends the current velocity every ``stream_period_s``
  (the boards zero a velocity that is not refreshed within ~0.1 s) and, when the caller has
  not commanded for ``watchdog_s``, sends zero velocity and counts ``watchdog_trips``. It also
  zeroes any joint driven into its position limit.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.drivers.threads import stop_threads
from tpc_hw.drivers.yarp import bottle, nameserver
from tpc_hw.drivers.yarp.bottle import Vocab, vocab
from tpc_hw.drivers.yarp.client import ReverseReader, RpcClient, StreamWriter
from tpc_hw.errors import (
    ConfigError,
    DeviceError,
    DeviceFaultError,
    DeviceIOError,
    LimitViolationError,
    NotConnectedError,
    ProtocolError,
)
from tpc_hw.interfaces import Device, State
from tpc_hw.kinds.arm import ARM, checked_command
from tpc_hw.samples import JointLimits, JointState, Stamp

ARM_JOINTS = tuple(range(7))
OK, FAIL, IS = vocab("ok"), vocab("fail"), vocab("is")
READ_POLL_S = 0.05


@dataclass(frozen=True)
class IcubYarpArmConfig:
    """Where the arm's controlboard is and how the driver streams to it."""

    name_server: str = "127.0.0.1:10000"
    """``host:port`` of the robot's yarpserver (never discovered by multicast)."""
    prefix: str = "/icub/right_arm"
    """Port prefix of the controlboard (``/icubSim/right_arm`` for the simulator)."""
    side: Literal["right", "left"] = "right"
    model: str = "icub-v2.5"
    """Robot model (:func:`tpc_hw.robot.models.robot_model`): URDF and default limits."""
    axes: int = ranged(16, 7, 64, "joints of the board (16 on the iCub arm: 7 arm + 9 hand)")
    client_name: str = "/tpc_hw/arm"
    watchdog_s: float = ranged(0.2, 0.02, 5.0, "no command for this long -> zero velocity, s")
    stream_period_s: float = ranged(0.02, 0.002, 0.05, "velocity refresh period, s")
    timeout_s: float = ranged(1.0, 0.05, 30.0, "connect and RPC timeout, s")
    dq_cap_rad_s: float = ranged(1.0, 0.01, 10.0, "velocity cap on top of the joint limits")
    velocity_window_s: float = ranged(0.04, 0.0, 1.0, "finite-difference window for dq, s")
    max_position_step_rad: float = ranged(0.2, 0.001, 3.2, "largest position-direct jump")

    def __post_init__(self) -> None:
        host, _, port = self.name_server.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"expected 'host:port', got {self.name_server!r}", key="name_server")
        if not self.prefix.startswith("/"):
            raise ConfigError(f"a port prefix starts with '/', got {self.prefix!r}", key="prefix")
        from tpc_hw.robot.models import robot_model

        try:
            robot_model(self.model)
        except ValueError as exc:
            raise ConfigError(str(exc), key="model") from exc
        if self.stream_period_s >= self.watchdog_s:
            raise ConfigError("stream_period_s must be shorter than watchdog_s",
                              key="stream_period_s")


def _reply_values(reply: list, what: Vocab) -> list:
    """The values of a ``[is] <what> v... [tsta] n t [ok]`` reply; ProtocolError otherwise."""
    if not reply or reply[-1] != OK or len(reply) < 2 or reply[0] != IS:
        raise ProtocolError(f"yarp: unexpected reply {reply!r} to get {what!r}")
    body = reply[2:-1]
    if len(body) >= 3 and body[-3] == vocab("tsta"):
        body = body[:-3]
    return body


class IcubYarpArm(Device[JointState]):
    """Backend ``icub.yarp`` (see the module docstring)."""

    protocol = "arm"
    config_class = IcubYarpArmConfig

    def __init__(self, config: Any = None, *, clock: Any = None, name: str = "", seed: int = 0):
        super().__init__(config, clock=clock, name=name, seed=seed)
        from tpc_hw.robot.models import robot_model

        cfg: IcubYarpArmConfig = self.config
        self._names = robot_model(cfg.model).joint_names(cfg.side)
        self._model_limits = robot_model(cfg.model).default_limits(cfg.side)
        self._limits = self._model_limits
        self._rpc: RpcClient | None = None
        self._cmd: StreamWriter | None = None
        self._state_reader: ReverseReader | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._io_error: DeviceError | None = None
        self._sample_lock = threading.Lock()
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=256)
        self._latest: JointState | None = None
        self._seq = 0
        self._cmd_lock = threading.Lock()
        self._mode = ""  # "", "vel", "posd": what the seven joints were switched to
        self._v_deg = np.zeros(len(ARM_JOINTS))
        self._t_cmd_ns = 0
        self.watchdog_trips = 0
        self.state_errors = 0
        self.peer_limit_sources: tuple[str, ...] = ()

    # -- protocol properties ------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def limits(self) -> JointLimits:
        return self._limits

    @property
    def model_name(self) -> str:
        """The robot model of this arm (:func:`tpc_hw.robot.models.robot_model`)."""
        return self.config.model

    @property
    def watchdog_s(self) -> float:
        return self.config.watchdog_s

    # -- lifecycle ----------------------------------------------------------------------------
    def _on_open(self) -> None:
        cfg: IcubYarpArmConfig = self.config
        host, _, port = cfg.name_server.rpartition(":")
        try:
            contacts = {s: nameserver.query(host, int(port), f"{cfg.prefix}/{s}", cfg.timeout_s)
                        for s in ("rpc:i", "command:i", "state:o")}
            c = contacts["rpc:i"]
            self._rpc = RpcClient(c.host, c.port, cfg.client_name + "/rpc", cfg.timeout_s)
            self._check_peer()
            self._limits = self._query_limits()
            c = contacts["command:i"]
            self._cmd = StreamWriter(c.host, c.port, cfg.client_name + "/cmd", cfg.timeout_s)
            c = contacts["state:o"]
            self._state_reader = ReverseReader(c.host, c.port, cfg.client_name + "/state",
                                               cfg.timeout_s)
            self._state_reader.settimeout(READ_POLL_S)
        except BaseException:
            self._close_ports()
            raise
        self._io_error = None
        self._history.clear()
        self._latest = None
        self._mode = ""
        self._v_deg[:] = 0.0
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._read_loop, name=f"{self.name}-state", daemon=True),
            threading.Thread(target=self._watchdog_loop, name=f"{self.name}-watchdog", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _on_activate(self) -> None:
        self._set_velocity_mode()
        with self._cmd_lock:
            self._v_deg[:] = 0.0
            self._t_cmd_ns = self.clock.now_ns()
        self._stream_velocity(self._v_deg)

    def _on_deactivate(self) -> None:
        self.stop()

    def _on_close(self) -> None:
        stop_threads(self._stop, self._threads)
        self._threads = []
        self._close_ports()

    def _on_recover(self) -> None:
        self._on_close()
        self._on_open()

    def _close_ports(self) -> None:
        for port in (self._state_reader, self._cmd, self._rpc):
            if port is not None:
                port.close()
        self._state_reader = self._cmd = self._rpc = None

    # -- RPC ----------------------------------------------------------------------------------
    def rpc(self, command: list) -> list:
        """One RPC exchange with ``<prefix>/rpc:i`` (a Bottle as a list)."""
        if self._rpc is None:
            raise NotConnectedError(f"{self.name}: not open")
        try:
            return self._rpc.call(command)
        except DeviceError as exc:  # the RPC connection is gone: the next read() reports it
            self._io_error = exc
            raise

    def _check_peer(self) -> None:
        reply = self.rpc([vocab("get"), vocab("prot")])
        if len(reply) < 4 or reply[0] != vocab("prot") or reply[1:3] != [1, 9]:
            raise ProtocolError(
                f"{self.name}: controlboard protocol {reply!r} is not YARP 3's 1.9.x "
                "(YARP 4 speaks thrift on <prefix>/nws/rpc:i, not supported)")
        axes = _reply_values(self.rpc([vocab("get"), vocab("axes")]), vocab("axes"))
        if axes != [self.config.axes]:
            raise ProtocolError(f"{self.name}: the board has {axes} axes, config says "
                                f"{self.config.axes}")

    def _query_limits(self) -> JointLimits:
        model = self._model_limits
        q_min, q_max = model.q_min.copy(), model.q_max.copy()
        dq_max = np.minimum(model.dq_max, self.config.dq_cap_rad_s)
        pos_from, vel_from = [], []
        for i, j in enumerate(ARM_JOINTS):
            reply = self.rpc([vocab("get"), vocab("llim"), j])
            if reply and reply[0] == IS:
                lo, hi = _reply_values(reply, vocab("llim"))[:2]
                if not hi > lo:
                    raise ProtocolError(f"{self.name}: joint {j} limits [{lo}, {hi}] are empty")
                q_min[i], q_max[i] = math.radians(lo), math.radians(hi)
                pos_from.append("peer")
            else:
                pos_from.append("config")
            reply = self.rpc([vocab("get"), vocab("vlim"), j])
            if reply and reply[0] == IS:
                _, vmax = _reply_values(reply, vocab("vlim"))[:2]
                if vmax > 0:
                    dq_max[i] = min(dq_max[i], math.radians(vmax))
                vel_from.append("peer")
            else:
                vel_from.append("config")
        self.peer_limit_sources = tuple(f"q:{p} dq:{v}" for p, v in
                                        zip(pos_from, vel_from, strict=True))
        sources = (
            f"q: {self.config.prefix}/rpc:i llim for joints "
            f"{[j for j, p in zip(ARM_JOINTS, pos_from, strict=True) if p == 'peer']}, else "
            + model.sources[0],
            f"dq: min(vlim of the peer, model, dq_cap_rad_s={self.config.dq_cap_rad_s}); "
            + model.sources[1],
            *model.sources[2:],
        )
        return JointLimits(self._names, q_min, q_max, dq_max, model.ddq_max.copy(),
                           model.dddq_max.copy(), sources)

    def _set_modes(self, mode: str) -> None:
        modes = [vocab(mode)] * len(ARM_JOINTS)
        reply = self.rpc([vocab("set"), vocab("icmd"), vocab("cmog"), len(ARM_JOINTS),
                          list(ARM_JOINTS), modes])
        if reply != [OK]:
            raise DeviceIOError(f"{self.name}: the board refused control mode [{mode}]: {reply!r}")
        # read back: a joint in hardware fault (or idle after a fault) keeps its mode
        got = _reply_values(self.rpc([vocab("get"), vocab("icmd"), vocab("cmds")]), vocab("cmds"))
        actual = got[0] if got and isinstance(got[0], list) else []
        if len(actual) != self.config.axes:
            raise ProtocolError(f"{self.name}: [get] [icmd] [cmds] answered {got!r}")
        wrong = [j for j in ARM_JOINTS if actual[j] != vocab(mode)]
        if wrong:
            modes = ", ".join(f"{self._names[j]}={actual[j]!r}" for j in wrong)
            raise DeviceFaultError(f"{self.name}: joints did not enter [{mode}]: {modes} "
                                   "(hardware fault or idle: fix the joint, then recover)")

    def _set_velocity_mode(self) -> None:
        if self._mode != "vel":
            self._set_modes("vel")
            self._mode = "vel"

    # -- state stream -------------------------------------------------------------------------
    def _read_loop(self) -> None:
        reader = self._state_reader
        n = self.config.axes
        while not self._stop.is_set() and reader is not None:
            try:
                messages = reader.receive()
            except DeviceError as exc:
                if not self._stop.is_set():
                    self._io_error = exc
                return
            for msg in messages:
                try:
                    values = bottle.decode(msg.payload)
                    if len(values) != n or not all(isinstance(v, float) for v in values):
                        raise ProtocolError(f"state:o carried {len(values)} values, not {n}")
                except ProtocolError:
                    self.state_errors += 1
                    continue
                self._on_state(np.radians(np.array(values[: len(ARM_JOINTS)])), msg.envelope)

    def _on_state(self, q: np.ndarray, envelope: str) -> None:
        t_host = self.clock.now_ns()
        t_dev: float | None = None
        with contextlib.suppress(ValueError, IndexError):
            t_dev = float(envelope.split()[1]) or None
        t = t_dev if t_dev is not None else t_host * 1e-9
        with self._sample_lock:
            self._seq += 1
            hist = self._history
            hist.append((t, q))
            window = self.config.velocity_window_s
            old = None
            for t_old, q_old in reversed(hist):
                if t - t_old >= window and t > t_old:
                    old = (t_old, q_old)
                    break
            if old is None and len(hist) >= 2 and t > hist[0][0]:
                old = hist[0]
            if old is None:
                return  # dq unknown yet: no OK sample
            dq = (q - old[1]) / (t - old[0])
            self._latest = JointState(Stamp(self._seq, t_host, t_dev), q, dq, self._names)

    def _read(self) -> JointState:
        if self._io_error is not None:
            raise self._io_error
        with self._sample_lock:
            latest = self._latest
        if latest is None:
            return ARM.waiting(self)
        return latest

    # -- commands -----------------------------------------------------------------------------
    def send_velocity(self, dq: np.ndarray) -> None:
        """Joint velocity target, rad/s (7,); beyond ``limits.dq_max`` -> stop and raise."""
        self._require_active("send_velocity")
        dq = checked_command(self, "velocity", dq)
        with self._cmd_lock:
            self._set_velocity_mode()
            self._v_deg = np.degrees(dq)
            self._t_cmd_ns = self.clock.now_ns()
            v = self._v_deg.copy()
        self._stream_velocity(v)

    def send_position(self, q: np.ndarray) -> None:
        """Position-direct target, rad (7,); outside the limits or too far -> stop and raise."""
        self._require_active("send_position")
        q = checked_command(self, "position", q)
        now = self._read()
        if now.stamp.ok:
            step = np.abs(q - now.q)
            if np.max(step) > self.config.max_position_step_rad:
                self.stop()
                raise LimitViolationError(
                    f"{self.name}: position step {np.max(step):.3f} rad beyond "
                    f"max_position_step_rad={self.config.max_position_step_rad}; arm stopped")
        with self._cmd_lock:
            if self._mode != "posd":
                self._set_modes("posd")
                self._mode = "posd"
            self._v_deg[:] = 0.0
            self._t_cmd_ns = self.clock.now_ns()
        head = [vocab("dpog"), len(ARM_JOINTS), list(ARM_JOINTS)]
        self._write(bottle.encode_command_message(head, np.degrees(q).tolist()))

    def stop(self) -> None:
        """Zero velocity now, in any open state (a no-op on a closed device)."""
        if self._cmd is None:
            return
        with self._cmd_lock:
            self._v_deg[:] = 0.0
            self._t_cmd_ns = self.clock.now_ns()
        with contextlib.suppress(DeviceError):
            self._stream_velocity(self._v_deg)

    def _stream_velocity(self, v_deg: np.ndarray) -> None:
        head = [vocab("vmog"), len(ARM_JOINTS), list(ARM_JOINTS)]
        self._write(bottle.encode_command_message(head, v_deg.tolist()))

    def _write(self, payload: bytes) -> None:
        cmd = self._cmd
        if cmd is None:
            raise NotConnectedError(f"{self.name}: not open")
        try:
            cmd.write(payload)
        except DeviceError as exc:
            self._io_error = exc
            raise

    # -- watchdog -----------------------------------------------------------------------------
    def _watchdog_loop(self) -> None:
        cfg: IcubYarpArmConfig = self.config
        while not self._stop.wait(cfg.stream_period_s):
            if self._state is not State.ACTIVE or self._mode != "vel":
                continue
            with self._cmd_lock:
                age_s = (self.clock.now_ns() - self._t_cmd_ns) * 1e-9
                if age_s > cfg.watchdog_s and self._v_deg.any():
                    self._v_deg[:] = 0.0
                    self.watchdog_trips += 1
                v = self._guard_limits(self._v_deg.copy())
            try:
                self._stream_velocity(v)
            except DeviceError:
                return  # the reader or the next read() reports it

    def _guard_limits(self, v_deg: np.ndarray) -> np.ndarray:
        """Zero the joints that would be driven further past a position limit."""
        latest = self._latest
        if latest is None:
            return v_deg
        lim = self._limits
        v_deg[(latest.q >= lim.q_max) & (v_deg > 0)] = 0.0
        v_deg[(latest.q <= lim.q_min) & (v_deg < 0)] = 0.0
        return v_deg
