"""``tpc-hw serve DEVICE... --rig RIG.toml``: run device daemons over zenoh.

Each named device of the rig is built from its backend (simulated or real), opened on the
monotonic clock (a daemon runs in real time, whatever ``[rig] clock`` says) and served by a
:class:`~tpc_hw.transport.server.DeviceServer` under ``tpc/<rig>/<device>``. The session listens
on ``--listen`` or, per device, on ``[transport] endpoints.<device>`` of the rig. SIGINT and
SIGTERM shut down cleanly: arms are stopped and deactivated, liveliness tokens withdrawn,
devices closed; the exit code is then 128 + the signal (130, 143), 0 after ``--max-s``. A line
``ready <rig> <device>... <endpoints>`` on stdout tells a supervisor the daemon is live.

Arguments are checked before anything opens (exit 2, one line): ``--rate`` and ``--watchdog``
positive and finite, each device named once, the listen ports free.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import re
import socket
import sys
import time

from tpc_hw.cli import signals
from tpc_hw.clock import MonotonicClock
from tpc_hw.config import Rig, build_device, load_rig
from tpc_hw.errors import ConfigError
from tpc_hw.transport.server import DeviceServer
from tpc_hw.transport.zenoh_config import from_transport, open_session

log = logging.getLogger("tpc_hw.cli.serve")


def listen_endpoints(rig: Rig, devices: list[str], listen: list[str] | None) -> list[str]:
    """The endpoints to listen on: ``--listen`` or the rig's ``[transport] endpoints``."""
    if listen:
        return list(listen)
    transport = rig.sections.get("transport")
    table = getattr(transport, "endpoints", {}) or {}
    out = []
    for name in devices:
        if name not in table:
            raise ConfigError(f"no endpoint for device {name!r}: pass --listen or set "
                              f"[transport] endpoints.{name}", source=rig.source, key="transport")
        out.append(str(table[name]))
    return sorted(set(out))


def build_servers(rig: Rig, devices: list[str], session: object, *, rate_hz: float | None = None,
                  watchdog_s: float | None = None,
                  allow_fault_injection: bool = False) -> list[DeviceServer]:
    """One unstarted server per device name, all sharing ``session``."""
    servers = []
    clock = MonotonicClock()
    for name in devices:
        if name not in rig.devices:
            raise ConfigError(f"no device {name!r}; the rig has {sorted(rig.devices)}",
                              source=rig.source, key="devices")
        spec = rig.devices[name]
        if spec.backend in {"remote", "replay"}:
            raise ConfigError(f"device {name!r} is a {spec.backend!r} proxy; serve the device "
                              f"itself where it is attached", source=rig.source,
                              key=f"devices.{name}.backend")
        device = build_device(spec, clock, seed=rig.meta.seed)
        servers.append(DeviceServer(device, rig=rig.meta.name, session=session, rate_hz=rate_hz,
                                    watchdog_s=watchdog_s,
                                    allow_fault_injection=allow_fault_injection))
    return servers


def check_positive(value: float | None, option: str) -> None:
    """ConfigError unless ``value`` is None or a finite number > 0."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(f"expected a finite number > 0, got {value!r}", key=option)


def check_devices(devices: list[str]) -> None:
    seen: set[str] = set()
    for name in devices:
        if name in seen:
            raise ConfigError(f"device {name!r} named twice; name each device once",
                              key="DEVICE")
        seen.add(name)


_TCP = re.compile(r"^tcp/(127\.0\.0\.1|localhost|\[::1\]):(\d+)$")


def check_listen_free(endpoints: list[str]) -> None:
    """ConfigError if a loopback TCP endpoint's port is already taken (another daemon)."""
    for ep in endpoints:
        m = _TCP.match(ep)
        if m is None:
            continue
        host = "::1" if m.group(1) == "[::1]" else "127.0.0.1"
        fam = socket.AF_INET6 if host == "::1" else socket.AF_INET
        with contextlib.closing(socket.socket(fam, socket.SOCK_STREAM)) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind((host, int(m.group(2))))
            except OSError as exc:
                raise ConfigError(f"cannot listen on {ep}: {exc.strerror} (another daemon on "
                                  f"that port?)", key="--listen") from exc


def open_listening(conf: dict, endpoints: list[str]) -> object:
    """A zenoh session; a failure to listen is a ConfigError naming the endpoints."""
    try:
        return open_session(conf)
    except ConfigError:
        raise
    except Exception as exc:  # zenoh's own ZError: the port was taken in the meantime
        raise ConfigError(f"cannot open a zenoh session listening on {', '.join(endpoints)}: "
                          f"{' '.join(str(exc).split())[:300]}", key="--listen") from exc


def stop_arm_and_wait(arm: object, name: str, wait_s: float = 1.0) -> float:
    """Deactivate (stop, refuse further motion) and wait until the measured |dq| is ~0 while
    the server still publishes it, so every client sees the arm come to rest. Returns the last
    max |dq| (rad/s; NaN if unreadable). Bounded by ``wait_s``; never raises DeviceError."""
    import numpy as np

    from tpc_hw.control.rig_session import STILL_RAD_S
    from tpc_hw.errors import DeviceError
    from tpc_hw.interfaces import State

    dq = float("nan")
    with contextlib.suppress(DeviceError):
        arm.stop()  # type: ignore[attr-defined]
        if arm.state is State.ACTIVE:  # type: ignore[attr-defined]
            arm.deactivate()  # type: ignore[attr-defined]
    deadline = time.monotonic() + wait_s
    while True:
        with contextlib.suppress(DeviceError):
            sample = arm.read()  # type: ignore[attr-defined]
            if sample.stamp.ok:
                dq = float(np.max(np.abs(sample.dq), initial=0.0))
        if dq < STILL_RAD_S or time.monotonic() >= deadline:
            break
        time.sleep(0.01)
    time.sleep(0.05)  # let the publisher send the still state
    log.info("%s: arm stopped (max |dq| %.4f rad/s)", name, dq)
    return dq


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=getattr(logging, args.log_level.upper()),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    check_positive(args.rate, "--rate")
    check_positive(args.watchdog, "--watchdog")
    check_positive(args.max_s, "--max-s")
    check_devices(args.devices)
    rig = load_rig(args.rig)
    endpoints = listen_endpoints(rig, args.devices, args.listen)
    for name in args.devices:  # every name and backend checked before a port is opened
        if name not in rig.devices:
            raise ConfigError(f"no device {name!r}; the rig has {sorted(rig.devices)}",
                              source=rig.source, key="devices")
    check_listen_free(endpoints)
    latch = signals.daemon_mode()  # signals set latch.event; the loop below stops the arms
    session = open_listening(from_transport(rig.sections.get("transport"), listen=endpoints,
                                            connect=args.connect or ()), endpoints)
    servers: list[DeviceServer] = []
    try:
        servers = build_servers(rig, args.devices, session, rate_hz=args.rate,
                                watchdog_s=args.watchdog,
                                allow_fault_injection=args.allow_fault_injection)
        for server in servers:
            server.start()
        print(f"ready {rig.meta.name} {' '.join(args.devices)} {' '.join(endpoints)}", flush=True)
        deadline = None if args.max_s is None else time.monotonic() + args.max_s
        while not latch.event.is_set():
            latch.event.wait(0.2)
            if deadline is not None and time.monotonic() >= deadline:
                break
    finally:
        for server in servers:  # arms first: stopped while their state is still published
            if server.protocol == "arm":
                stop_arm_and_wait(server.device, server.name)
        for server in reversed(servers):
            try:
                server.stop()
            except Exception:  # keep stopping the others
                log.exception("stopping %s", server.name)
        session.close()  # type: ignore[attr-defined]
    if latch.signum is not None:
        log.info("signal %d: stopped", latch.signum)
        return 128 + latch.signum
    log.info("stopped")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run device daemons over zenoh")
    p.add_argument("devices", nargs="+", metavar="DEVICE", help="device name(s) of the rig")
    p.add_argument("--rig", default="default", help="rig TOML file (default: embedded rig)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7501 (repeatable)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--rate", type=float, default=None, help="publish rate, Hz (default: device)")
    p.add_argument("--watchdog", type=float, default=None,
                   help="arm command watchdog, s (default: the arm's own)")
    p.add_argument("--allow-fault-injection", action="store_true",
                   help="answer the inject_fault rpc (tests only)")
    p.add_argument("--max-s", type=float, default=None, help="stop after this long, s")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    p.set_defaults(func=_run)
