"""DeviceServer: one device (any backend) served over zenoh (DESIGN.md §5).

The server opens the device, then

* publishes every new sample on ``tpc/<rig>/<device>/state`` (binary codec), polling the
  device at its ``rate_hz`` (or ``rate_hz`` given here);
* answers the queryables ``@rpc/<method>`` (status, config, limits, activate, deactivate,
  recover, stop; inject_fault only when enabled for tests) and, for its device's kind
  (:mod:`tpc_hw.kinds`), each property (e.g. ``taxel_ids``) and extra method (e.g.
  ``calibrate_baseline``) by name;
* for an arm, subscribes to ``.../cmd`` and forwards the command stream, accepting a command
  only with a valid proof of the owner's session (:mod:`tpc_hw.transport.auth`: the secret the
  daemon handed out in the ``activate`` reply, an HMAC per command, no replays), and
  republishes what it accepted, with who sent it, on ``.../cmd_accepted`` (for recorders);
* checks the same proof on every state-changing RPC (activate while owned, deactivate,
  recover, calibrate_baseline, inject_fault); ``stop`` is open to every peer;
* tells a refused or ended owner on ``.../@session`` (its proxy raises NotOwnerError);
* runs the kind's extra methods (calibrations) in a worker thread beside the publisher (at
  most :data:`MAX_CALIBRATION_S`), for the owning session only, so no RPC stops a stream;
* holds the liveliness token ``.../@alive`` while it serves.

Resume is gated (:mod:`tpc_hw.transport.resume`): after activate, a watchdog stop, a stop, a
refused command or a pause longer than the watchdog, an arm accepts motion again only from the
measured state (ruckig-limited toward the client's position target, a velocity ramped from the
measured velocity).

Safety of the arm does not depend on the client: the server runs its own command watchdog
(no command for ``watchdog_s`` while ACTIVE -> ``stop()``), stops and deactivates the arm and
ends the session when the owning client's liveliness token disappears, and stops, deactivates
and closes it on shutdown. A payload that does not decode, a command from a stranger, a
command the device refuses: each is counted (``status`` shows the counts), logged, and the
server carries on. A device fault (read raises DeviceError) is published as a ``Fault``
message on the state key.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from typing import Any

import numpy as np

from tpc_hw.errors import DeviceError, DeviceIOError, LifecycleError, ProtocolError
from tpc_hw.interfaces import Device, State
from tpc_hw.kinds import get_kind
from tpc_hw.samples import JointState, Stamp
from tpc_hw.transport import codec, keys, rpc
from tpc_hw.transport.auth import NotOwnerError, OwnerSession, attachment_session
from tpc_hw.transport.resume import ResumeGate, Setpoint
from tpc_hw.transport.zenoh_config import open_session

log = logging.getLogger("tpc_hw.transport.server")

DEFAULT_RATE_HZ = 100.0
FAULT_REPEAT_S = 1.0
"""While the device is in ERROR, the Fault message is re-published at this period (s)."""
MAX_CALIBRATION_S = 10.0
"""Longest ``calibrate_baseline`` a daemon runs (s); longer requests are refused."""
NOTICE_PERIOD_S = 0.1
"""At most one 'command refused' notice per session per this period (s)."""


class _Deferred:
    """An RPC result computed in a worker thread (the query is answered from there)."""

    def __init__(self, fn: Any) -> None:
        self.fn = fn


class DeviceServer:
    """Serve ``device`` under ``tpc/<rig>/<device.name>``; ``session_conf`` is a zenoh dict."""

    def __init__(
        self,
        device: Device,
        *,
        rig: str,
        session_conf: dict[str, Any] | None = None,
        session: Any = None,
        rate_hz: float | None = None,
        watchdog_s: float | None = None,
        allow_fault_injection: bool = False,
    ) -> None:
        self.device = device
        self.rig = keys.check_name(rig, "rig name")
        self.name = keys.check_name(device.name, "device name")
        self.protocol = device.protocol
        self._kind = get_kind(self.protocol)
        self._conf = session_conf
        self._session = session
        self._own_session = session is None
        cfg_rate = getattr(device.config, "rate_hz", None)
        self.rate_hz = float(rate_hz or cfg_rate or DEFAULT_RATE_HZ)
        dev_wd = getattr(device, "watchdog_s", None) if self.protocol == "arm" else None
        self.watchdog_s = float(watchdog_s or dev_wd or 0.2)
        self.allow_fault_injection = allow_fault_injection
        self.rejected = codec.RejectCounter()
        self.published = 0
        self.commands = 0
        self.watchdog_stops = 0
        self.client_losses = 0
        self.last_command_error = ""
        self._session_owner: OwnerSession | None = None
        self._gate: ResumeGate | None = None
        self._measured: JointState | None = None
        self._accepted_pub: Any = None
        self._notice_pub: Any = None
        self._last_notice: dict[str, float] = {}
        self._ended: dict[str, OwnerSession] = {}  # recent sessions, to sign their refusals
        self._calibration: threading.Thread | None = None
        self.calibrations = 0
        self._last_cmd_mono = 0.0
        self._watchdog_fired = False
        self._last_seq: int | None = None
        self._last_fault_mono = -1e9
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._entities: list[Any] = []
        self._token: Any = None
        self._pub: Any = None
        self._inject_next = False

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> DeviceServer:
        """Open the device, declare keys, publish in a background thread, then go live."""
        self.device.open()
        if self._session is None:
            self._session = open_session(self._conf or {})
        s = self._session
        r, n = self.rig, self.name
        self._pub = s.declare_publisher(keys.state_key(r, n))
        self._notice_pub = s.declare_publisher(keys.session_key(r, n))
        for method in keys.rpc_methods():
            self._entities.append(
                s.declare_queryable(keys.rpc_key(r, n, method), self._make_rpc_handler(method)))
        self._entities.append(
            s.liveliness().declare_subscriber(keys.client_wildcard(r, n), self._on_client))
        if self.protocol == "arm":
            self._gate = ResumeGate(self.device.limits)  # type: ignore[attr-defined]
            self._accepted_pub = s.declare_publisher(keys.accepted_key(r, n))
            self._entities.append(s.declare_subscriber(keys.cmd_key(r, n), self._on_cmd))
        self._thread = threading.Thread(target=self._run, name=f"serve-{n}", daemon=True)
        self._thread.start()
        self._token = s.liveliness().declare_token(keys.alive_key(r, n))
        log.info("serving %s (%s) as %s at %.1f Hz", n, self.protocol, keys.device_prefix(r, n),
                 self.rate_hz)
        return self

    def stop(self) -> None:
        """Stop the arm, withdraw the token, close the device and the session. Idempotent."""
        self._stop.set()
        with self._lock:
            self._safe_stop("server shutdown")
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._calibration is not None:
            self._calibration.join(timeout=MAX_CALIBRATION_S + 2.0)
        for ent in (self._token, *self._entities, self._pub, self._accepted_pub,
                    self._notice_pub):
            if ent is not None:
                with contextlib.suppress(Exception):  # already gone with the session
                    ent.undeclare()
        self._token, self._pub, self._entities = None, None, []
        self._accepted_pub = self._notice_pub = None
        with self._lock:
            try:
                self.device.close()
            except DeviceError as exc:
                log.warning("%s: close failed: %s", self.name, exc)
        if self._own_session and self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> DeviceServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait(self, stop_event: threading.Event, max_s: float | None = None) -> None:
        """Block until ``stop_event`` is set (or ``max_s`` elapsed)."""
        deadline = None if max_s is None else time.monotonic() + max_s
        while not stop_event.is_set():
            left = 0.5 if deadline is None else min(0.5, deadline - time.monotonic())
            if left <= 0:
                return
            stop_event.wait(left)

    # -- publishing --------------------------------------------------------------------------
    def publish_latest(self) -> bool:
        """Read the device once and publish the sample if it is new; True if published."""
        with self._lock:
            if self.device.state is State.ERROR:
                now = time.monotonic()
                if now - self._last_fault_mono >= FAULT_REPEAT_S:
                    self._publish_fault(self.device.last_error)
                return False
            try:
                if self._inject_next:
                    self._inject_next = False
                    self.device.fail(DeviceIOError(f"{self.name}: injected fault (test)"))
                    self._safe_stop("injected fault")
                    self._publish_fault(self.device.last_error)
                    return False
                sample = self.device.read()
            except DeviceError as exc:
                log.warning("%s: device fault: %s", self.name, exc)
                self._safe_stop("device fault")
                self._publish_fault(exc)
                return False
            seq = sample.stamp.seq
            if seq == self._last_seq or seq < 0:
                return False
            self._last_seq = seq
            if self.protocol == "arm":
                self._measured = sample
            payload = codec.encode(sample)
        self._pub.put(payload)
        self.published += 1
        return True

    def _publish_fault(self, exc: BaseException | None) -> None:
        self._last_fault_mono = time.monotonic()
        fault = codec.Fault(Stamp(self.published, time.monotonic_ns()),
                            type(exc).__name__ if exc else "DeviceError", str(exc or ""))
        if self._pub is not None:
            self._pub.put(codec.encode(fault))

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.publish_latest()
                self._check_watchdog()
                self._tick_gate()
            except Exception:  # never let the loop die; the token stays truthful
                log.exception("%s: publish loop error", self.name)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -10 * period:
                next_t = time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    # -- sessions and arm safety -----------------------------------------------------------
    @property
    def _owner(self) -> str | None:
        """The owner's client id (public), None when no session owns the device."""
        return None if self._session_owner is None else self._session_owner.client

    def _safe_stop(self, why: str) -> None:
        """Stop and deactivate the device and end the session (the owner is told)."""
        if self.device.state is State.CLOSED:
            return
        if self.protocol == "arm":
            try:
                self.device.stop()  # type: ignore[attr-defined]
            except DeviceError as exc:
                log.warning("%s: stop (%s) failed: %s", self.name, why, exc)
            if self._gate is not None:
                self._gate.close()
        if self.device.state is State.ACTIVE:
            try:
                self.device.deactivate()
            except DeviceError as exc:
                log.warning("%s: deactivate (%s) failed: %s", self.name, why, exc)
        sess = self._session_owner
        if sess is not None:
            level = logging.INFO if why == "deactivate requested" else logging.WARNING
            log.log(level, "%s: stopped and deactivated, session of %s ended: %s", self.name,
                    sess.client, why)
            self._notice(sess.sign_notice({"event": "ended", "client": sess.client,
                                           "reason": why}))
            if len(self._ended) >= 8:
                self._ended.pop(next(iter(self._ended)))
            self._ended[sess.session_id] = sess
        self._session_owner = None

    def _notice(self, body: dict[str, Any]) -> None:
        pub = self._notice_pub
        if pub is None:
            return
        try:
            pub.put(json.dumps(body).encode())
        except Exception as exc:  # the session may be closing
            log.debug("%s: notice not sent: %s", self.name, exc)

    def _refuse(self, session_id: str, exc: Exception) -> None:
        """Count a refused command; if it names a session this daemon ended, tell that
        session's owner (signed, rate-limited). A refused command naming the *current* session
        is a forgery: the owner is not refused and is not told anything."""
        self.rejected.add(exc)
        self.last_command_error = str(exc)
        ended = self._ended.get(session_id)
        if ended is None:
            return
        now = time.monotonic()
        if now - self._last_notice.get(session_id, -1e9) < NOTICE_PERIOD_S:
            return
        if len(self._last_notice) > 64:
            self._last_notice.clear()
        self._last_notice[session_id] = now
        self._notice(ended.sign_notice({"event": "refused", "reason": str(exc)}))

    def _check_watchdog(self) -> None:
        if self.protocol != "arm":
            return
        with self._lock:
            if self.device.state is not State.ACTIVE:
                return
            silent = time.monotonic() - self._last_cmd_mono
            if silent > self.watchdog_s and not self._watchdog_fired:
                self._watchdog_fired = True
                self.watchdog_stops += 1
                log.warning("%s: no command for %.3f s: watchdog stop", self.name, silent)
                if self._gate is not None:
                    self._gate.close()
                try:
                    self.device.stop()  # type: ignore[attr-defined]
                except DeviceError as exc:
                    log.warning("%s: watchdog stop failed: %s", self.name, exc)

    def _tick_gate(self) -> None:
        """While the resume gate is closed with a target, send its next setpoint."""
        gate = self._gate
        if gate is None or not gate.closed:
            return
        with self._lock:
            if self.device.state is not State.ACTIVE or self._watchdog_fired:
                return
            try:
                sp = gate.tick(time.monotonic())
            except ValueError as exc:
                self._motion_refused(exc)
                return
            if sp is not None:
                self._send(sp)

    def _send(self, sp: Setpoint) -> bool:
        try:
            if sp.kind == "velocity":
                self.device.send_velocity(sp.values)  # type: ignore[attr-defined]
            else:
                self.device.send_position(sp.values)  # type: ignore[attr-defined]
            return True
        except (DeviceError, ValueError) as exc:
            self._motion_refused(exc)
            return False

    def _motion_refused(self, exc: Exception) -> None:
        self.last_command_error = f"{type(exc).__name__}: {exc}"
        log.warning("%s: command refused: %s", self.name, exc)
        self._safe_stop_motion()

    def _on_client(self, sample: Any) -> None:
        import zenoh

        if sample.kind != zenoh.SampleKind.DELETE:
            return
        token = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            sess = self._session_owner
            if sess is not None and token == (sess.token or sess.client):
                self.client_losses += 1
                self._safe_stop(f"client {sess.client} vanished")

    def _on_cmd(self, sample: Any) -> None:
        payload = sample.payload.to_bytes()
        try:
            cmd = codec.decode(payload)
            if not isinstance(cmd, codec.ArmCommand):
                raise codec.CodecError(f"expected an ArmCommand, got {type(cmd).__name__}")
        except (codec.CodecError, ValueError) as exc:
            self.rejected.add(exc)
            log.warning("%s: rejected command payload: %s", self.name, exc)
            return
        att = sample.attachment
        proof = att.to_bytes() if att is not None else None
        claimed = attachment_session(proof)
        accepted: codec.AcceptedCommand | None = None
        with self._lock:
            sess = self._session_owner
            if cmd.kind == "stop":  # open to every peer (safety); recorded as the owner's if
                self._safe_stop_motion()  # it carries the owner's proof
                owner = ""
                if sess is not None and claimed == sess.session_id:
                    with contextlib.suppress(NotOwnerError):
                        sess.verify_command(payload, proof)
                        owner = sess.client
                accepted = self._accepted(cmd, owner, sess.session_id if owner else "")
            else:
                try:
                    if sess is None:
                        raise NotOwnerError(f"no session owns {self.name} (activate first)")
                    sess.verify_command(payload, proof)
                    if self.device.state is not State.ACTIVE:
                        raise LifecycleError(f"{self.name} is {self.device.state.value}")
                except LifecycleError as exc:
                    self._refuse(claimed, type(exc)(f"command refused: {exc}"))
                    return
                accepted = self._accept_motion(cmd, sess)
        if accepted is not None and self._accepted_pub is not None:
            with contextlib.suppress(Exception):
                self._accepted_pub.put(codec.encode(accepted))

    def _accept_motion(self, cmd: codec.ArmCommand, sess: OwnerSession
                       ) -> codec.AcceptedCommand | None:
        gate = self._gate
        assert gate is not None
        now = time.monotonic()
        if now - self._last_cmd_mono > self.watchdog_s:
            gate.close()  # a pause as long as the watchdog: resume from the measured state
        self._last_cmd_mono = now
        self._watchdog_fired = False
        values = np.asarray(cmd.values, dtype=float)
        try:
            if gate.needs_measured(cmd.kind):
                js = self._measured if self._measured is not None else self.device.read()
                q, dq = np.asarray(js.q, dtype=float), np.asarray(js.dq, dtype=float)
                if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
                    raise ValueError("no measured joint state to resume from")
                sp = gate.command(cmd.kind, values, q, dq, now)
            else:
                sp = gate.command(cmd.kind, values, values, values, now)
        except (DeviceError, ValueError) as exc:
            self._motion_refused(exc)
            return None
        if not self._send(sp):
            gate.close()
            return None
        self.commands += 1
        return self._accepted(cmd, sess.client, sess.session_id)

    def _accepted(self, cmd: codec.ArmCommand, client: str, session: str
                  ) -> codec.AcceptedCommand:
        stamp = Stamp(cmd.stamp.seq, self.device.clock.now_ns())
        return codec.AcceptedCommand(stamp, cmd.kind, cmd.values, client, session)

    def _safe_stop_motion(self) -> None:
        if self._gate is not None:
            self._gate.close()
        try:
            self.device.stop()  # type: ignore[attr-defined]
        except DeviceError as exc:
            log.warning("%s: stop failed: %s", self.name, exc)

    # -- rpc ---------------------------------------------------------------------------------
    def _make_rpc_handler(self, method: str):
        def handler(query: Any) -> None:
            def call() -> Any:
                payload = query.payload
                args = rpc.loads(payload.to_bytes() if payload is not None else None)
                if not isinstance(args, dict):
                    raise ProtocolError("rpc arguments must be a JSON object")
                return self._rpc(method, args)

            self._answer(method, query, call, from_peer=True)

        return handler

    def _answer(self, method: str, query: Any, call: Any, *, from_peer: bool) -> None:
        """Reply to ``query`` with ``call()``'s result or error; a :class:`_Deferred` result
        is answered from a worker thread when its function returns. A ProtocolError of the
        peer's arguments (``from_peer``) is counted as a rejected payload."""
        try:
            result = call()
            if isinstance(result, _Deferred):
                threading.Thread(target=self._answer, args=(method, query, result.fn),
                                 kwargs={"from_peer": False}, name=f"rpc-{method}",
                                 daemon=True).start()
                return
            body = rpc.ok(result)
        except (DeviceError, ValueError, TypeError) as exc:
            if from_peer and isinstance(exc, ProtocolError):
                self.rejected.add(exc)
            body = rpc.error(exc)
        except Exception as exc:  # a bug must not take the daemon down
            log.exception("%s: rpc %s failed", self.name, method)
            body = rpc.error(exc)
        try:
            query.reply(query.key_expr, body)
        except Exception as exc:
            log.warning("%s: rpc %s reply failed: %s", self.name, method, exc)

    def status(self) -> dict[str, Any]:
        d = self.device
        out: dict[str, Any] = {
            "device": self.name, "rig": self.rig, "protocol": self.protocol,
            "backend": type(d).__name__, "state": d.state.value,
            "error": str(d.last_error) if d.state is State.ERROR else "",
            "rate_hz": self.rate_hz, "published": self.published,
            "rejected": self.rejected.total, "rejected_by_reason": self.rejected.by_reason,
            "owner": self._owner, "commands": self.commands,
            "session": None if self._session_owner is None else self._session_owner.session_id,
            "calibrating": self._calibration is not None and self._calibration.is_alive(),
            "calibrations": self.calibrations,
            "watchdog_s": self.watchdog_s, "watchdog_stops": self.watchdog_stops,
            "client_losses": self.client_losses, "last_command_error": self.last_command_error,
        }
        if self._kind.properties:  # a proxy opens with one RPC, not one per property
            out["properties"] = {p: getattr(d, p) for p in self._kind.properties}
        if self.protocol == "arm":
            out["joint_names"] = list(d.joint_names)  # type: ignore[attr-defined]
            out["device_watchdog_s"] = float(d.watchdog_s)  # type: ignore[attr-defined]
            out["model_name"] = getattr(d, "model_name", None)  # tpc_hw.robot.models
            gate = self._gate
            out["resume_gate"] = "open" if gate is not None and not gate.closed else "closed"
        return out

    def _rpc(self, method: str, args: dict[str, Any]) -> Any:
        d = self.device
        with self._lock:
            if method == "status":
                return self.status()
            if method == "config":
                return d.config
            if method == "limits":
                self._need("arm", method)
                lim = d.limits  # type: ignore[attr-defined]
                return {"names": list(lim.names), "q_min": lim.q_min, "q_max": lim.q_max,
                        "dq_max": lim.dq_max, "ddq_max": lim.ddq_max,
                        "dddq_max": lim.dddq_max, "sources": list(lim.sources)}
            kind_rpcs = keys.kind_rpc_methods()
            if method in kind_rpcs and method not in self._kind.methods:
                if method not in self._kind.properties:
                    raise LifecycleError(f"{method} is not served by {self.protocol} devices")
                return getattr(d, method)
            if method == "stop":
                if self.protocol == "arm":
                    self._safe_stop_motion()
                return d.state.value
            sess = self._session_owner
            if method == "activate":
                client = str(args.get("client", ""))
                if not client:
                    raise LifecycleError("activate needs the client id")
                if sess is not None and (sess.client != client or "auth" not in args):
                    raise NotOwnerError(f"already active for client {sess.client} "
                                        f"(session {sess.session_id})")
                if sess is not None:
                    sess.verify_rpc(method, args)
                d.activate()
                self._resume_from_here()
                if sess is not None:
                    return {"state": d.state.value, "session": sess.session_id}
                token = str(args.get("token", "") or client)
                keys.check_name(token, "client token")
                sess = self._session_owner = OwnerSession(client, token)
                log.info("%s: activated for client %s, session %s", self.name, client,
                         sess.session_id)
                # the secret goes only into this reply, to this querier
                return {"state": d.state.value, "session": sess.session_id,
                        "secret": sess.secret.hex()}
            if method in ("deactivate", "recover", "inject_fault", *self._kind.methods):
                if sess is not None:
                    sess.verify_rpc(method, args)
                elif method in self._kind.methods:
                    raise NotOwnerError(f"{method} needs a session: activate first")
            if method == "deactivate":
                if sess is not None:
                    self._safe_stop("deactivate requested")
                return d.state.value
            if method == "recover":
                d.recover()
                self._last_seq = None
                return d.state.value
            if method in self._kind.methods:
                return self._run_method(method, args)
            if method == "inject_fault":
                if not self.allow_fault_injection:
                    raise LifecycleError("fault injection is disabled on this daemon")
                self._inject_next = True
                return "armed"
        raise ProtocolError(f"unknown rpc method {method!r}")

    def _run_method(self, method: str, args: dict[str, Any]) -> _Deferred:
        """Start the kind's extra method (e.g. a calibration) in a worker beside the publisher
        (the stream keeps flowing); the reply comes when it ends (``duration_s`` at most
        :data:`MAX_CALIBRATION_S`)."""
        kwargs = {k: args[k] for k in self._kind.method_args(method) if k in args}
        duration = float(kwargs.get("duration_s", 1.0))
        if not 0.0 < duration <= MAX_CALIBRATION_S:
            raise ValueError(f"duration_s must be in (0, {MAX_CALIBRATION_S:g}] s, "
                             f"got {duration:g}")
        if self._calibration is not None and self._calibration.is_alive():
            raise LifecycleError("a calibration is already running")
        done = threading.Event()
        results: list[Any] = []
        errors: list[BaseException] = []

        def run() -> None:
            try:
                results.append(getattr(self.device, method)(**kwargs))
                self.calibrations += 1
            except BaseException as exc:
                errors.append(exc)
            finally:
                done.set()

        self._calibration = threading.Thread(target=run, name=method, daemon=True)
        self._calibration.start()

        def wait() -> Any:
            done.wait(duration + 5.0)
            if errors:
                raise errors[0]
            if not done.is_set():
                raise DeviceIOError(f"{self.name}: {method} did not finish")
            return results[0]

        return _Deferred(wait)

    def _resume_from_here(self) -> None:
        self._last_cmd_mono = time.monotonic()
        self._watchdog_fired = False
        if self._gate is not None:
            self._gate.close()

    def _need(self, protocol: str, method: str) -> None:
        if self.protocol != protocol:
            raise LifecycleError(f"{method} is only for {protocol} devices, "
                                 f"this is {self.protocol}")
