"""DeviceServer: one device (any backend) served over zenoh (DESIGN.md §5).

The server opens the device, then

* publishes every new sample on ``tpc/<rig>/<device>/state`` (binary codec), polling the
  device at its ``rate_hz`` (or ``rate_hz`` given here);
* answers the queryables ``@rpc/<method>`` (status, config, limits, taxel_ids, activate,
  deactivate, recover, stop, calibrate_baseline; inject_fault only when enabled for tests);
* for an arm, subscribes to ``.../cmd`` and forwards the command stream, accepting it only from
  the client that activated the arm (zenoh attachment = client id);
* holds the liveliness token ``.../@alive`` while it serves.

Safety of the arm does not depend on the client: the server runs its own command watchdog
(no command for ``watchdog_s`` while ACTIVE -> ``stop()``), stops and deactivates the arm when
the owning client's liveliness token disappears, and stops, deactivates and closes it on
shutdown. A payload that does not decode, a command from a stranger, a command the device
refuses: each is counted (``status`` shows the counts), logged, and the server carries on.
A device fault (read raises DeviceError) is published as a ``Fault`` message on the state key.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from typing import Any

import numpy as np

from tpc_hw.errors import DeviceError, DeviceIOError, LifecycleError, ProtocolError
from tpc_hw.interfaces import Device, State
from tpc_hw.samples import Stamp
from tpc_hw.transport import codec, keys, rpc
from tpc_hw.transport.zenoh_config import open_session

log = logging.getLogger("tpc_hw.transport.server")

DEFAULT_RATE_HZ = 100.0
FAULT_REPEAT_S = 1.0
"""While the device is in ERROR, the Fault message is re-published at this period (s)."""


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
        self._owner: str | None = None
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
        for method in keys.RPC_METHODS:
            self._entities.append(
                s.declare_queryable(keys.rpc_key(r, n, method), self._make_rpc_handler(method)))
        if self.protocol == "arm":
            self._entities.append(s.declare_subscriber(keys.cmd_key(r, n), self._on_cmd))
            self._entities.append(
                s.liveliness().declare_subscriber(keys.client_wildcard(r, n), self._on_client))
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
        for ent in (self._token, *self._entities, self._pub):
            if ent is not None:
                with contextlib.suppress(Exception):  # already gone with the session
                    ent.undeclare()
        self._token, self._pub, self._entities = None, None, []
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
            except Exception:  # never let the loop die; the token stays truthful
                log.exception("%s: publish loop error", self.name)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -10 * period:
                next_t = time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    # -- arm safety --------------------------------------------------------------------------
    def _safe_stop(self, why: str) -> None:
        if self.protocol != "arm" or self.device.state is State.CLOSED:
            return
        try:
            self.device.stop()
        except DeviceError as exc:
            log.warning("%s: stop (%s) failed: %s", self.name, why, exc)
        if self.device.state is State.ACTIVE:
            try:
                self.device.deactivate()
            except DeviceError as exc:
                log.warning("%s: deactivate (%s) failed: %s", self.name, why, exc)
        if self._owner is not None:
            level = logging.INFO if why == "deactivate requested" else logging.WARNING
            log.log(level, "%s: arm stopped and deactivated: %s", self.name, why)
        self._owner = None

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
                try:
                    self.device.stop()
                except DeviceError as exc:
                    log.warning("%s: watchdog stop failed: %s", self.name, exc)

    def _on_client(self, sample: Any) -> None:
        import zenoh

        if sample.kind != zenoh.SampleKind.DELETE:
            return
        client = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if client == self._owner:
                self.client_losses += 1
                self._safe_stop(f"client {client} vanished")

    def _on_cmd(self, sample: Any) -> None:
        try:
            cmd = codec.decode(sample.payload.to_bytes())
            if not isinstance(cmd, codec.ArmCommand):
                raise codec.CodecError(f"expected an ArmCommand, got {type(cmd).__name__}")
        except (codec.CodecError, ValueError) as exc:
            self.rejected.add(exc)
            log.warning("%s: rejected command payload: %s", self.name, exc)
            return
        att = sample.attachment
        client = att.to_bytes().decode(errors="replace") if att is not None else ""
        with self._lock:
            if cmd.kind == "stop":
                self._safe_stop_motion()
                return
            if client != self._owner or self.device.state is not State.ACTIVE:
                exc = LifecycleError(f"command from {client!r} refused: owner {self._owner!r}, "
                                     f"device {self.device.state.value}")
                self.rejected.add(exc)
                self.last_command_error = str(exc)
                return
            self._last_cmd_mono = time.monotonic()
            self._watchdog_fired = False
            try:
                if cmd.kind == "velocity":
                    self.device.send_velocity(np.asarray(cmd.values))  # type: ignore[attr-defined]
                else:
                    self.device.send_position(np.asarray(cmd.values))  # type: ignore[attr-defined]
                self.commands += 1
            except (DeviceError, ValueError) as exc:
                self.last_command_error = f"{type(exc).__name__}: {exc}"
                log.warning("%s: command refused: %s", self.name, exc)
                self._safe_stop_motion()

    def _safe_stop_motion(self) -> None:
        try:
            self.device.stop()  # type: ignore[attr-defined]
        except DeviceError as exc:
            log.warning("%s: stop failed: %s", self.name, exc)

    # -- rpc ---------------------------------------------------------------------------------
    def _make_rpc_handler(self, method: str):
        def handler(query: Any) -> None:
            try:
                payload = query.payload
                args = rpc.loads(payload.to_bytes() if payload is not None else None)
                if not isinstance(args, dict):
                    raise ProtocolError("rpc arguments must be a JSON object")
                body = rpc.ok(self._rpc(method, args))
            except (DeviceError, ValueError, TypeError) as exc:
                if isinstance(exc, ProtocolError):
                    self.rejected.add(exc)
                body = rpc.error(exc)
            except Exception as exc:  # a bug must not take the daemon down
                log.exception("%s: rpc %s failed", self.name, method)
                body = rpc.error(exc)
            try:
                query.reply(query.key_expr, body)
            except Exception as exc:
                log.warning("%s: rpc %s reply failed: %s", self.name, method, exc)

        return handler

    def status(self) -> dict[str, Any]:
        d = self.device
        out: dict[str, Any] = {
            "device": self.name, "rig": self.rig, "protocol": self.protocol,
            "backend": type(d).__name__, "state": d.state.value,
            "error": str(d.last_error) if d.state is State.ERROR else "",
            "rate_hz": self.rate_hz, "published": self.published,
            "rejected": self.rejected.total, "rejected_by_reason": self.rejected.by_reason,
            "owner": self._owner, "commands": self.commands,
            "watchdog_s": self.watchdog_s, "watchdog_stops": self.watchdog_stops,
            "client_losses": self.client_losses, "last_command_error": self.last_command_error,
        }
        if self.protocol == "arm":
            out["joint_names"] = list(d.joint_names)  # type: ignore[attr-defined]
            out["device_watchdog_s"] = float(d.watchdog_s)  # type: ignore[attr-defined]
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
            if method == "taxel_ids":
                self._need("skin", method)
                return np.asarray(d.taxel_ids)  # type: ignore[attr-defined]
            if method == "activate":
                client = str(args.get("client", ""))
                if not client:
                    raise LifecycleError("activate needs the client id")
                if self._owner not in (None, client) and d.state is State.ACTIVE:
                    raise LifecycleError(f"already active for client {self._owner}")
                d.activate()
                self._owner = client
                self._last_cmd_mono = time.monotonic()
                self._watchdog_fired = False
                return d.state.value
            if method == "deactivate":
                self._safe_stop("deactivate requested")
                d.deactivate()
                return d.state.value
            if method == "recover":
                d.recover()
                self._last_seq = None
                return d.state.value
            if method == "stop":
                if self.protocol == "arm":
                    self._safe_stop_motion()
                return d.state.value
            if method == "calibrate_baseline":
                self._need("skin", method)
                duration = float(args.get("duration_s", 1.0))
                if not 0.0 <= duration <= 60.0:
                    raise ValueError("duration_s must be in [0, 60]")
                d.calibrate_baseline(duration)  # type: ignore[attr-defined]
                return d.state.value
            if method == "inject_fault":
                if not self.allow_fault_injection:
                    raise LifecycleError("fault injection is disabled on this daemon")
                self._inject_next = True
                return "armed"
        raise ProtocolError(f"unknown rpc method {method!r}")

    def _need(self, protocol: str, method: str) -> None:
        if self.protocol != protocol:
            raise LifecycleError(f"{method} is only for {protocol} devices, "
                                 f"this is {self.protocol}")
