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
    "activate",
    "deactivate",
    "recover",
    "stop",
    "inject_fault",
)
"""Methods every daemon answers (``limits`` for arms, ``inject_fault`` only when started with
fault injection enabled, for tests); :func:`rpc_methods` adds those of the device kinds."""


def kind_rpc_methods() -> tuple[str, ...]:
    """The properties and extra methods of every kind of :mod:`tpc_hw.kinds` (e.g. the skin's
    ``taxel_ids`` and ``calibrate_baseline``), each answered as an RPC of that name."""
    from tpc_hw.kinds import all_kinds

    out: list[str] = []
    for kind in all_kinds().values():
        out += [m for m in (*kind.properties, *kind.methods) if m not in out]
    return tuple(out)


def rpc_methods() -> tuple[str, ...]:
    """Every RPC a daemon may answer: :data:`RPC_METHODS` and :func:`kind_rpc_methods`."""
    return RPC_METHODS + tuple(m for m in kind_rpc_methods() if m not in RPC_METHODS)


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
    methods = rpc_methods()
    if method not in methods:
        raise ConfigError(f"unknown rpc method {method!r}; expected one of {list(methods)}")
    return f"{device_prefix(rig, device)}/@rpc/{method}"


def alive_key(rig: str, device: str) -> str:
    return f"{device_prefix(rig, device)}/@alive"


def client_key(rig: str, device: str, client_id: str) -> str:
    return f"{device_prefix(rig, device)}/@client/{check_name(client_id, 'client id')}"


def client_wildcard(rig: str, device: str) -> str:
    return f"{device_prefix(rig, device)}/@client/*"


def stream_wildcard(rig: str, stream: str) -> str:
    """The ``stream`` (``state``, ``cmd``, ``cmd_accepted``) of every device of a rig."""
    if stream not in STREAMS:
        raise ConfigError(f"unknown stream {stream!r}; expected one of {list(STREAMS)}")
    return f"{ROOT}/{check_name(rig, 'rig name')}/*/{stream}"


def rig_streams(rig: str) -> str:
    """Every state and cmd stream of a rig (what a recorder subscribes to)."""
    return f"{ROOT}/{check_name(rig, 'rig name')}/*/*"


def parse_stream_key(key: str) -> tuple[str, str, str]:
    """``tpc/<rig>/<device>/<stream>`` -> (rig, device, stream); ConfigError otherwise."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[3] not in STREAMS:
        raise ConfigError(f"not a tpc-hw stream key: {key!r}")
    return parts[1], parts[2], parts[3]
