"""Zenoh key expressions of the tpc-hw daemons (DESIGN.md §5).

::

    tpc/<rig>/<device>/state          samples (codec payloads), published by the daemon
    tpc/<rig>/<device>/cmd            arm command stream, published by the one active client
    tpc/<rig>/<device>/cmd_accepted   the commands the daemon accepted, with who sent them
    tpc/<rig>/<device>/@rpc/<method>  queryables: status, config, limits, calibration, lifecycle
    tpc/<rig>/<device>/@alive         liveliness token of the daemon
    tpc/<rig>/<device>/@client/<id>   liveliness token of a client that activated the device
    tpc/<rig>/<device>/@session       the daemon's notices to owners (JSON: session ended,
                                      command refused), so a refused owner is told

Chunks starting with ``@`` are zenoh *verbatim* chunks: wildcards never match them, so a
recorder subscribing to ``tpc/<rig>/**`` sees the streams but not the RPC or liveliness keys.
"""

from __future__ import annotations

import re

from tpc_hw.errors import ConfigError

ROOT = "tpc"
_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")

RPC_METHODS: tuple[str, ...] = (
    "status",
    "config",
    "limits",
    "taxel_ids",
    "activate",
    "deactivate",
    "recover",
    "stop",
    "calibrate_baseline",
    "inject_fault",
)
"""Methods a daemon answers (``limits`` for arms, ``taxel_ids``/``calibrate_baseline`` for
skins, ``inject_fault`` only when started with fault injection enabled, for tests)."""


STREAMS: tuple[str, ...] = ("state", "cmd", "cmd_accepted")
"""The recorded streams of a device (the last chunk of a stream key)."""


def check_name(name: str, what: str = "name") -> str:
    """A rig or device name usable as one key chunk (letters, digits, ``_ . -``)."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(f"{what} {name!r} must be letters, digits, '_', '.' or '-'")
    return name


def device_prefix(rig: str, device: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig name')}/{check_name(device, 'device name')}"


def state_key(rig: str, device: str) -> str:
    return f"{device_prefix(rig, device)}/state"


def cmd_key(rig: str, device: str) -> str:
    return f"{device_prefix(rig, device)}/cmd"


def accepted_key(rig: str, device: str) -> str:
    return f"{device_prefix(rig, device)}/cmd_accepted"


def session_key(rig: str, device: str) -> str:
    return f"{device_prefix(rig, device)}/@session"


def rpc_key(rig: str, device: str, method: str) -> str:
    if method not in RPC_METHODS:
        raise ConfigError(f"unknown rpc method {method!r}; expected one of {list(RPC_METHODS)}")
    return f"{device_prefix(rig, device)}/@rpc/{method}"


def alive_key(rig: str, device: str) -> str:
    return f"{device_prefix(rig, device)}/@alive"


def client_key(rig: str, device: str, client_id: str) -> str:
    return f"{device_prefix(rig, device)}/@client/{check_name(client_id, 'client id')}"


def client_wildcard(rig: str, device: str) -> str:
    return f"{device_prefix(rig, device)}/@client/*"


def rig_streams(rig: str) -> str:
    """Every state and cmd stream of a rig (what a recorder subscribes to)."""
    return f"{ROOT}/{check_name(rig, 'rig name')}/*/*"


def parse_stream_key(key: str) -> tuple[str, str, str]:
    """``tpc/<rig>/<device>/<stream>`` -> (rig, device, stream); ConfigError otherwise."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[3] not in STREAMS:
        raise ConfigError(f"not a tpc-hw stream key: {key!r}")
    return parts[1], parts[2], parts[3]
