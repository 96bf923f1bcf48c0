"""Remote proxies: the four device protocols over zenoh (backend ``remote``).

A ``[devices.NAME]`` table with ``backend = "remote"`` names the ``protocol``, the ``rig`` and
``device`` the daemon serves, and the ``connect`` endpoints of that daemon::

    [devices.right_arm]
    backend = "remote"
    protocol = "arm"
    rig = "lab"
    device = "right_arm"
    connect = ["tcp/127.0.0.1:7501"]

``RemoteDevice(config)`` returns the proxy for ``config.protocol``, implementing the same
protocol as a local backend, so the control loop cannot tell where a device runs. The proxy is
generic over the kinds of :mod:`tpc_hw.kinds`: the kind gives the sample type, the empty
sample, the merge rule (``"sum"``: touchpad motion received between two reads is added, so
none is lost in transit), the properties (fetched from the daemon on ``open()`` and after every
extra method) and the extra methods (run on the daemon for this proxy's session; a proxy that
is not ACTIVE activates for the call and deactivates after it). Only the arm has a proxy of its
own (:class:`RemoteArm`: limits, the command stream).

Stamps: ``seq``, ``t_device_s`` and ``status`` are the daemon's; ``t_host_ns`` is the time the
sample *arrived here*, on this device's injected clock, so ``read_latest(max_age_s)`` measures
age on the client's own clock even across machines. Staleness is bounded: when no sample arrived
for ``stale_after_s`` or the daemon's liveliness token is gone, ``read()`` returns the newest
sample with status TIMEOUT (``read_latest`` raises StaleDataError); it turns OK again as soon as
the daemon publishes again. A daemon-side device fault arrives as a ``Fault`` message: the next
``read()`` raises DeviceIOError and the proxy enters ERROR; ``recover()`` asks the daemon to
recover.

Ownership: ``activate()`` opens a session on the daemon (any protocol); the daemon's reply holds
the session secret, and every later command and state-changing RPC of this proxy carries its
HMAC (:mod:`tpc_hw.transport.auth`). A proxy whose session the daemon ended or refused (told on
``.../@session``) reads ``state`` INACTIVE and its next command raises
:class:`~tpc_hw.transport.auth.NotOwnerError`. An ACTIVE arm whose daemon vanishes reads
stale, and its next command raises DeviceIOError (ERROR): the restarted daemon's arm is
inactive, so the client must ``recover()`` and ``activate()`` again on purpose.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.errors import (
    DeviceError,
    DeviceIOError,
    DeviceTimeoutError,
    ProtocolError,
)
from tpc_hw.interfaces import AnyProtocolDevice, State
from tpc_hw.kinds import STR, check_protocol, get_kind
from tpc_hw.kinds.arm import checked_command
from tpc_hw.samples import JointLimits, JointState, Stamp, Status
from tpc_hw.transport import codec, keys, rpc
from tpc_hw.transport.auth import ClientSession, NotOwnerError
from tpc_hw.transport.server import MAX_CALIBRATION_S
from tpc_hw.transport.zenoh_config import open_session, production_config, session_dict

log = logging.getLogger("tpc_hw.transport.remote")

SIGNED_RPCS = frozenset({"activate", "deactivate", "recover", "inject_fault"})
"""RPCs that carry the owner's proof when this proxy holds a session (and every extra method
of the device's kind)."""


@dataclass(frozen=True)
class RemoteConfig:
    """Where the daemon is. TLS fields (paths) select the production profile when all set."""

    protocol: str
    """A device kind of :mod:`tpc_hw.kinds` (``touchpads``, ``skin``, ``imu``, ``arm``, ...)."""
    device: str
    rig: str = "default"
    connect: tuple[str, ...] = ()
    stale_after_s: float = ranged(0.5, 0.005, 60.0, "no sample for this long -> TIMEOUT (s)")
    rpc_timeout_s: float = ranged(2.0, 0.01, 60.0, "wait for a daemon reply (s)")
    activate_timeout_s: float = ranged(10.0, 0.01, 600.0, "wait for activate (s): device I/O")
    open_timeout_s: float = ranged(5.0, 0.0, 600.0, "wait for the daemon on open() (s)")
    root_ca_certificate: str = ""
    certificate: str = ""
    private_key: str = ""

    def __post_init__(self) -> None:
        check_protocol(self.protocol)

    def session_conf(self) -> dict[str, Any]:
        if self.root_ca_certificate and self.certificate and self.private_key:
            return production_config(connect=self.connect,
                                     root_ca_certificate=self.root_ca_certificate,
                                     certificate=self.certificate, private_key=self.private_key)
        return session_dict(connect=self.connect)


class RemoteDevice(AnyProtocolDevice):
    """Base of the proxies: session, subscriptions, staleness, RPC, faults."""

    config_class: ClassVar[type] = RemoteConfig
    protocol: ClassVar[str] = ""

    def __init__(self, config: RemoteConfig, *, clock: Any = None, name: str = "",
                 seed: int = 0, session: Any = None) -> None:
        super().__init__(config, clock=clock, name=name or config.device, seed=seed)
        self._kind = get_kind(self.protocol)
        self._signed = SIGNED_RPCS | set(self._kind.methods)
        self._props: dict[str, Any] = {
            p: f.empty_value(self._kind.default_sizes) for p, f in self._kind.properties.items()}
        self._acc: Any = None  # samples merged since the last read ("sum" kinds)
        self.rig = keys.check_name(config.rig, "rig name")
        self.device = keys.check_name(config.device, "device name")
        self._given_session = session
        self._session: Any = None
        self._entities: list[Any] = []
        self._rx_lock = threading.Lock()
        self._latest: Any = None
        self._raw: bytes | None = None
        self._latest_rx_ns = 0
        self._latest_rx_mono = 0.0
        self._alive = False
        self._alive_changes = 0
        self._pending_fault: DeviceError | None = None
        self._lost_while_active = False
        self.rejected = codec.RejectCounter()
        self.received = 0
        self._listeners: list[Any] = []
        self.client_id = "c" + uuid.uuid4().hex[:16]
        self.remote_status: dict[str, Any] = {}
        self._client_token: Any = None
        self._token_name = ""
        self._activations = 0
        self._owner_session: ClientSession | None = None
        self._session_lost = ""

    # -- lifecycle hooks ---------------------------------------------------------------------
    def _on_open(self) -> None:
        self._session = self._given_session or open_session(self.config.session_conf())
        s, r, d = self._session, self.rig, self.device
        try:
            self._entities.append(s.declare_subscriber(keys.state_key(r, d), self._on_state))
            self._entities.append(s.liveliness().declare_subscriber(
                keys.alive_key(r, d), self._on_alive, history=True))
            self._entities.append(s.declare_subscriber(keys.session_key(r, d), self._on_notice))
            changes = self._alive_changes
            self.remote_status = self._wait_for_daemon()
            # a busy host may deliver the daemon's liveliness token after its status reply:
            # it answered, so it is alive unless its token came and went meanwhile (else
            # deactivate and commands would take it for gone)
            with self._rx_lock:
                self._alive = self._alive or self._alive_changes == changes
            if self.remote_status.get("protocol") != self.protocol:
                got = self.remote_status.get("protocol")
                raise ProtocolError(f"{self.name}: daemon serves a {got!r} device, "
                                    f"this proxy is {self.protocol!r}")
            self._on_remote_open()
        except BaseException:
            self._teardown()
            raise

    def _wait_for_daemon(self) -> dict[str, Any]:
        deadline = time.monotonic() + self.config.open_timeout_s
        last: Exception | None = None
        while True:
            left = deadline - time.monotonic()
            try:
                return self._call("status", timeout=max(0.05, min(self.config.rpc_timeout_s, left)))
            except DeviceTimeoutError as exc:
                last = exc
            if time.monotonic() >= deadline:
                raise DeviceTimeoutError(
                    f"{self.name}: no daemon at {keys.device_prefix(self.rig, self.device)} "
                    f"via {list(self.config.connect)} within {self.config.open_timeout_s} s "
                    f"({last})")
            time.sleep(0.05)

    def _on_remote_open(self) -> None:
        """Fetch what the protocol needs from the daemon (the kind's properties)."""
        self._fetch_properties(self.remote_status.get("properties"))

    def _fetch_properties(self, known: dict[str, Any] | None = None) -> None:
        """The kind's properties from ``known`` (the daemon's status reply) or, for those not
        in it, one RPC each."""
        known = known if isinstance(known, dict) else {}
        for name, f in self._kind.properties.items():
            value = f.coerce(known[name] if name in known else self._call(name))
            got = (len(value),) if f.dtype == STR else np.shape(value)
            if f.dtype != STR and (len(got) != len(f.shape) or any(
                    isinstance(w, int) and w != h for w, h in zip(f.shape, got, strict=False))):
                raise ProtocolError(f"{self.name}: {name} of shape {got}, expected {f.shape}")
            self._props[name] = value

    def _kind_property(self, name: str) -> Any:
        value = self._props[name]
        return value.copy() if isinstance(value, np.ndarray) else value

    def _kind_method(self, name: str, args: dict[str, Any]) -> Any:
        """Run the kind's extra method on the daemon (module docstring)."""
        self._require_open(name)
        duration = args.get("duration_s")
        if duration is not None and not 0.0 < float(duration) <= MAX_CALIBRATION_S:
            raise ValueError(f"{self.name}: calibration duration must be in "
                             f"(0, {MAX_CALIBRATION_S:g}] s, got {duration}")
        wait = float(duration if duration is not None else 0.0) + self.config.rpc_timeout_s
        with self._lock:
            transient = self._state is not State.ACTIVE
            if transient:
                self.activate()
            try:
                self._check_owner(name)
                result = self._call(name, dict(args), timeout=wait)
            finally:
                if transient:
                    self.deactivate()
            self._fetch_properties()
        return np.asarray(result) if isinstance(result, list) else result

    @property
    def state(self) -> State:
        if self._state is State.ACTIVE and self._session_lost:
            return State.INACTIVE  # the daemon ended or refused this client's session
        return self._state

    @property
    def session_id(self) -> str:
        """The daemon's id of this proxy's session ("" when it owns nothing); public."""
        s = self._owner_session
        return "" if s is None else s.session_id

    def _on_activate(self) -> None:
        if self._client_token is None:
            # a fresh token per activation: the DELETE of the previous one may still be on
            # its way and must not end the new session
            self._activations += 1
            self._token_name = f"{self.client_id}.{self._activations}"
            self._client_token = self._session.liveliness().declare_token(
                keys.client_key(self.rig, self.device, self._token_name))
        reply = self._call("activate", {"client": self.client_id, "token": self._token_name},
                           timeout=self.config.activate_timeout_s)
        if isinstance(reply, dict) and "secret" in reply:
            self._owner_session = ClientSession(str(reply["session"]),
                                                bytes.fromhex(str(reply["secret"])))
        elif self._owner_session is None:
            raise ProtocolError(f"{self.name}: activate reply without a session: {reply!r:.200}")
        self._session_lost = ""

    def _on_deactivate(self) -> None:
        self._lost_while_active = False
        try:
            if self._alive and self._owner_session is not None and not self._session_lost:
                self._call("deactivate")
        finally:
            self._release()

    def _release(self) -> None:
        """Forget the session and withdraw the client token."""
        self._owner_session = None
        self._session_lost = ""
        if self._client_token is not None:
            try:
                self._client_token.undeclare()
            except Exception as exc:  # the session may be closed already
                log.debug("%s: token undeclare: %s", self.name, exc)
            finally:
                self._client_token = None

    def _check_owner(self, what: str) -> None:
        """Raise NotOwnerError (and become INACTIVE) if the daemon ended or refused this
        proxy's session; call with the device lock held."""
        reason = self._session_lost
        if reason and self._state is State.ACTIVE:
            self._state = State.INACTIVE
            self._release()
            raise NotOwnerError(f"{self.name}: {what} refused: the daemon no longer accepts "
                                f"this client as owner ({reason}); activate() again")

    def _on_notice(self, sample: Any) -> None:
        try:
            body = rpc.loads(sample.payload.to_bytes())
        except ProtocolError as exc:
            self._reject(exc)
            return
        if not isinstance(body, dict):
            return
        mine = self._owner_session
        if mine is not None and body.get("event") in ("ended", "refused") and \
                mine.verify_notice(body):
            self._session_lost = f"{body.get('event')}: {body.get('reason', '')}"
            log.info("%s: session %s %s", self.name, mine.session_id, self._session_lost)

    def _on_close(self) -> None:
        self._release()
        self._teardown()

    def _teardown(self) -> None:
        for ent in self._entities:
            with contextlib.suppress(Exception):
                ent.undeclare()
        self._entities = []
        if self._session is not None and self._given_session is None:
            self._session.close()
        self._session = None
        with self._rx_lock:
            self._latest = None
            self._raw = None
            self._alive = False

    def _on_recover(self) -> None:
        if not self._alive:
            raise DeviceIOError(f"{self.name}: daemon not alive; cannot recover")
        self._call("recover")
        with self._rx_lock:
            self._pending_fault = None
            self._latest = None
            self._raw = None

    # -- callbacks (zenoh threads: never take the device lock here) --------------------------
    def _on_state(self, sample: Any) -> None:
        # keep zenoh's callback short: check the header, store the bytes; the body is
        # validated and decoded by the reader (only the samples actually read are decoded)
        payload = sample.payload.to_bytes()
        try:
            t, stamp = codec.peek_header(payload)
            msg = codec.decode(payload) if (t == codec.T_FAULT or not self._lazy) else None
        except codec.CodecError as exc:
            self._reject(exc)
            return
        now = self.clock.now_ns()
        with self._rx_lock:
            if isinstance(msg, codec.Fault):
                self._pending_fault = DeviceIOError(
                    f"{self.name}: remote device fault: {msg.error}: {msg.message}")
                return
            if t != self._kind.code:
                self._reject(ProtocolError(f"wrong sample type {codec.type_name(t)}"))
                return
            if msg is None:
                self._raw = payload
            else:
                self._accept(msg)
            self._latest_rx_ns = now
            self._latest_rx_mono = time.monotonic()
            self.received += 1
        for fn in self._listeners:
            try:
                fn(stamp, now)
            except Exception:  # a listener's bug must not stop the stream
                log.exception("%s: sample listener failed", self.name)

    def _reject(self, exc: Exception) -> None:
        self.rejected.add(exc)
        log.warning("%s: rejected payload: %s", self.name, exc)

    def _decode_pending(self) -> None:
        """Decode the newest stored payload (under ``_rx_lock``); a bad one is counted and the
        previous good sample stays."""
        raw, self._raw = self._raw, None
        if raw is None:
            return
        try:
            msg = codec.decode(raw)
        except codec.CodecError as exc:
            self._reject(exc)
            return
        self._accept(msg)

    def add_listener(self, fn: Any) -> None:
        """Call ``fn(stamp, rx_ns)`` for every sample as it arrives (on a zenoh thread; keep
        it short): the daemon's :class:`Stamp` and the arrival time on this device's clock."""
        self._listeners.append(fn)

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        alive = sample.kind == zenoh.SampleKind.PUT
        with self._rx_lock:
            self._alive = alive
            self._alive_changes += 1
            if not alive and self.protocol == "arm" and self._state is State.ACTIVE:
                # reads go stale; the next command fails (the daemon's arm is no longer ours)
                self._lost_while_active = True
        log.log(logging.INFO if alive else logging.WARNING, "%s: daemon %s", self.name,
                "alive" if alive else "gone")

    # -- reading -----------------------------------------------------------------------------
    @property
    def _lazy(self) -> bool:
        """Store payloads and decode on read; a "sum" kind decodes each on arrival to add it."""
        return self._kind.merge == "latest"

    @property
    def daemon_alive(self) -> bool:
        """The daemon's liveliness token is present."""
        return self._alive

    def _accept(self, msg: Any) -> None:
        if self._kind.merge != "latest":
            acc = self._acc
            msg = msg if acc is None else self._kind.merge_samples(acc, msg)
            self._acc = msg
        self._latest = msg

    def _take(self) -> Any:
        out = self._acc
        if out is None:
            return self._latest
        # a later read without new samples reports nothing added since this read
        self._latest = self._kind.consumed(out)
        self._acc = None
        return out

    def _read(self) -> Any:
        with self._rx_lock:
            if self._pending_fault is not None:
                exc, self._pending_fault = self._pending_fault, None
                raise exc
            self._decode_pending()
            msg = self._take()
            rx_ns = self._latest_rx_ns
            fresh = self._alive and (time.monotonic() - self._latest_rx_mono
                                     <= self.config.stale_after_s)
        if msg is None:
            return self._empty(Stamp(-1, self.clock.now_ns(), None, Status.WAITING_FOR_FIRST_READ))
        st = msg.stamp
        status = st.status if fresh else Status.TIMEOUT
        return codec.restamp(msg, Stamp(st.seq, rx_ns, st.t_device_s, status))

    def _empty(self, stamp: Stamp) -> Any:
        return self._kind.empty_like(stamp, self._props)

    # -- rpc ---------------------------------------------------------------------------------
    def _call(self, method: str, args: dict[str, Any] | None = None,
              timeout: float | None = None) -> Any:
        if self._session is None:
            raise DeviceIOError(f"{self.name}: not connected")
        t = self.config.rpc_timeout_s if timeout is None else timeout
        where = f"{self.name}: rpc {method}"
        args = dict(args or {})
        owner = self._owner_session
        if owner is not None and method in self._signed:
            args = owner.sign_rpc(method, args)
        t0 = time.monotonic()
        replies = self._session.get(keys.rpc_key(self.rig, self.device, method),
                                    payload=rpc.dumps(args), timeout=t)
        for reply in replies:
            if reply.ok is not None:
                return rpc.unwrap(rpc.loads(reply.ok.payload.to_bytes()), where)
        waited = time.monotonic() - t0
        raise DeviceTimeoutError(f"{where}: no reply within {t} s" if waited >= t * 0.9 else
                                 f"{where}: no daemon answered (after {waited:.2f} s)")

    def remote_call(self, method: str, **args: Any) -> Any:
        """Call a daemon queryable by name (status, config, inject_fault, ...)."""
        return self._call(method, args)


class RemoteArm(RemoteDevice):
    """ArmJoints proxy. Commands are checked here against the daemon's limits by the one arm
    check (:func:`tpc_hw.kinds.arm.checked_command`: refused -> stop + LimitViolationError, as
    on a local backend) and streamed on ``.../cmd``; the
    daemon checks again and runs its own watchdog. ``activate`` declares a client liveliness
    token: if this process dies the daemon stops and deactivates the arm."""

    protocol = "arm"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._cmd_pub: Any = None
        self._cmd_seq = 0
        # empty until open() fetches them from the daemon
        self._names: tuple[str, ...] = ()
        empty = np.zeros(0)
        self._limits = JointLimits((), empty, empty, empty, empty, empty)
        self._watchdog_s = float("nan")

    def _on_remote_open(self) -> None:
        lim = self._call("limits")
        self._limits = JointLimits(
            tuple(lim["names"]), *(np.asarray(lim[k], dtype=float)
                                   for k in ("q_min", "q_max", "dq_max", "ddq_max", "dddq_max")),
            sources=tuple(lim.get("sources", ())))
        self._names = tuple(self.remote_status.get("joint_names", lim["names"]))
        self._watchdog_s = float(self.remote_status.get("device_watchdog_s", 0.2))
        self._cmd_pub = self._session.declare_publisher(keys.cmd_key(self.rig, self.device))
        self._entities.append(self._cmd_pub)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def limits(self) -> JointLimits:
        return self._limits

    @property
    def model_name(self) -> str | None:
        """The daemon's arm's robot model (:mod:`tpc_hw.robot.models`); None before open."""
        return self.remote_status.get("model_name") if self.remote_status else None

    @property
    def watchdog_s(self) -> float:
        return self._watchdog_s

    def _publish(self, kind: str, values: np.ndarray) -> None:
        self._cmd_seq += 1
        cmd = codec.ArmCommand(Stamp(self._cmd_seq, self.clock.now_ns()), kind, values)
        payload = codec.encode(cmd)
        owner = self._owner_session
        if owner is None:  # a stop from a proxy that owns nothing: open to every peer
            self._cmd_pub.put(payload)
        else:
            self._cmd_pub.put(payload, attachment=owner.sign_command(payload))

    def _command(self, kind: str, values: np.ndarray) -> None:
        with self._lock:
            self._check_owner(f"send_{kind}")
            self._require_active(f"send_{kind}")
            with self._rx_lock:
                fault = self._pending_fault
                lost = self._lost_while_active
            if fault is not None or lost or not self._alive:
                exc = fault or DeviceIOError(
                    f"{self.name}: daemon {'vanished while active' if lost else 'not alive'}")
                self.fail(exc)
                raise exc
            v = checked_command(self, kind, values)
            self._publish(kind, v)

    def send_velocity(self, dq: np.ndarray) -> None:
        """Joint velocity target, rad/s, (7,)."""
        self._command("velocity", dq)

    def send_position(self, q: np.ndarray) -> None:
        """Joint position target, rad, (7,)."""
        self._command("position", q)

    def stop(self) -> None:
        """Zero velocity now: a stop on the command stream and, best effort, the stop RPC."""
        self._require_open("stop")
        if self._cmd_pub is None:
            return
        self._publish("stop", np.zeros(len(self._names)))
        if self._alive:
            try:
                self._call("stop", timeout=min(0.5, self.config.rpc_timeout_s))
            except DeviceError as exc:
                log.warning("%s: stop rpc: %s", self.name, exc)

    def _empty(self, stamp: Stamp) -> JointState:
        return self._kind.empty_like(stamp, {"names": self._names})
