"""Daemons inside the test process: a :class:`DeviceServer` on a sim device, on loopback.

In-process, so a test can read the server's counters and the device's state directly; the
clients are proxies or raw sessions of their own, as other hosts would be. Subprocess daemons
are in :mod:`tests.transport.daemons`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from tpc_hw.clock import MonotonicClock
from tpc_hw.sim_backends.arm import SimArm, SimArmConfig
from tpc_hw.transport.server import DeviceServer
from tpc_hw.transport.zenoh_config import free_port


def free_endpoint(scheme: str = "tcp") -> str:
    """``SCHEME/127.0.0.1:PORT`` on a port free now (loopback only)."""
    return f"{scheme}/127.0.0.1:{free_port()}"


def sim_arm() -> SimArm:
    """The served arm: 200 Hz on the monotonic clock; its own watchdog is long (5 s), so what a
    test sees stop the arm is the daemon (its watchdog, liveliness, ownership)."""
    return SimArm(SimArmConfig(rate_hz=200.0, watchdog_s=5.0), clock=MonotonicClock(),
                  name="right_arm")


@contextlib.contextmanager
def served(device: Any, rig: str, session_conf: dict[str, Any],
           **server_kw: Any) -> Iterator[DeviceServer]:
    """``device`` served for ``rig`` with ``session_conf`` (its listen endpoints) while the block
    runs; the server (and with it the device) is stopped however the block ends."""
    server = DeviceServer(device, rig=rig, session_conf=session_conf, **server_kw).start()
    try:
        yield server
    finally:
        server.stop()
