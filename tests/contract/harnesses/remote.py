"""Harnesses for the ``remote`` backend: a sim device of every kind behind a real daemon.

``make`` starts ``python -m tpc_hw serve`` for one sim device on a free loopback port (with fault
injection enabled) and yields a :class:`~tpc_hw.transport.remote.RemoteDevice`; ``freeze``
SIGSTOPs the daemon (a hung process), ``break_`` asks it to fault its device.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from typing import Any

from tests.contract.harness import Harness
from tests.transport.daemons import Daemon, write_rig
from tpc_hw.clock import Clock
from tpc_hw.kinds import all_kinds
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice

RIG = "contract"
_DEVICES = {kind: {"backend": f"sim.{kind}"} for kind in sorted(all_kinds())}
"""The sim backend of every kind (``sim.<kind>``) behind a daemon."""
_DEVICES["arm"].update(side="right", rate_hz=200.0)
_DAEMONS: dict[int, Daemon] = {}


def _maker(protocol: str, silent: bool = False) -> Any:
    """``make`` of the remote proxy of ``protocol``; ``silent``: its daemon's sim device loses
    every sample (``faults.drop_prob = 1``), so the proxy never gets data."""

    @contextlib.contextmanager
    def make(clock: Clock) -> Iterator[Any]:
        with tempfile.TemporaryDirectory(prefix="tpc-remote-") as tmp:
            rig = write_rig(tmp, RIG, {protocol: _DEVICES[protocol]})
            if silent:
                rig.write_text(f"{rig.read_text()}\n[devices.{protocol}.faults]\n"
                               "drop_prob = 1.0\n")
            with Daemon(rig, [protocol], extra=["--allow-fault-injection"]) as daemon:
                cfg = RemoteConfig(protocol=protocol, device=protocol, rig=RIG,
                                   connect=(daemon.endpoint,), stale_after_s=0.3,
                                   open_timeout_s=15.0)
                dev = RemoteDevice(cfg, clock=clock, name="remote")
                _DAEMONS[id(dev)] = daemon
                try:
                    yield dev
                finally:
                    daemon.thaw()
                    dev.close()
                    del _DAEMONS[id(dev)]

    return make


def daemon_of(dev: Any) -> Daemon:
    return _DAEMONS[id(dev)]


HARNESSES = [
    Harness(
        name="remote",
        protocol=protocol,
        make=_maker(protocol),
        make_silent=_maker(protocol, silent=True),
        freeze=lambda dev: daemon_of(dev).freeze(),
        break_=lambda dev: dev.remote_call("inject_fault"),
        sample_period_s=0.06,
        first_sample_timeout_s=5.0,
        stale_after_s=0.5,
    )
    for protocol in _DEVICES
]
