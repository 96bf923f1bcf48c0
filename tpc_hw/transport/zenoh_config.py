"""Zenoh session configurations: loopback tests, lab deployments, TLS + access control.

Every session is a **peer** with **multicast scouting off** and explicit endpoints, so nothing
leaves the links the operator wrote down (DESIGN.md §5). A daemon *listens* on its endpoint; a
client *connects* to the daemons it uses. Connection retries are short (100 ms .. 500 ms) so a
restarted daemon is found again within about half a second, and the link lease is 3 s so a
daemon whose machine loses power is declared dead within a bounded time (a killed process on a
live machine closes its TCP socket at once and is seen immediately).

The production profile (:func:`production_config`) adds TLS (mutual authentication by
certificate) and an access-control list so that only the control host may publish arm
commands; see ``docs/transport.md`` for a worked example. Configurations are built as plain
dicts and handed to ``zenoh.Config.from_json5`` (JSON is valid JSON5).
"""

from __future__ import annotations

import atexit
import contextlib
import json
import socket
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from tpc_hw.errors import ConfigError

LEASE_MS = 3000
"""Link lease (ms): a silent peer is declared gone after this long (liveliness tokens drop)."""

RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
"""Reconnection schedule to the configured ``connect`` endpoints."""


@dataclass(frozen=True)
class TransportConfig:
    """The ``[transport]`` table of a rig: where each daemon listens, TLS and ACL files.

    ``endpoints`` maps a device name to the endpoint its daemon listens on, e.g.
    ``{ right_arm = "tcp/127.0.0.1:7501" }``. ``tls`` selects the production profile; its file
    paths are resolved relative to the current directory.
    """

    endpoints: dict[str, str] = field(default_factory=dict)
    tls: bool = False
    root_ca_certificate: str = ""
    certificate: str = ""
    private_key: str = ""
    control_host_cert_name: str = ""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (bind to port 0, read it back, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def check_endpoint(endpoint: str) -> str:
    """Validate a zenoh locator ``proto/host:port``; ConfigError otherwise."""
    proto, sep, addr = endpoint.partition("/")
    host, colon, port = addr.rpartition(":")
    if not sep or proto not in {"tcp", "tls", "udp", "quic"} or not colon or not host:
        raise ConfigError(f"expected an endpoint like 'tcp/127.0.0.1:7447', got {endpoint!r}")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"endpoint {endpoint!r}: port must be 1..65535")
    return endpoint


def session_dict(
    *, listen: Sequence[str] = (), connect: Sequence[str] = (), extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The config dict of a peer with scouting off, listening/connecting on explicit endpoints."""
    conf: dict[str, Any] = {
        "mode": "peer",
        "listen": {"endpoints": [check_endpoint(e) for e in listen]},
        "connect": {
            "endpoints": [check_endpoint(e) for e in connect],
            "timeout_ms": -1,
            "exit_on_failure": False,
            "retry": dict(RETRY),
        },
        "scouting": {
            "multicast": {"enabled": False},
            "gossip": {"enabled": False},
        },
        "transport": {"link": {"tx": {"lease": LEASE_MS, "keep_alive": 4}}},
    }
    for key, value in (extra or {}).items():
        conf[key] = value
    return conf


def production_config(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    root_ca_certificate: str,
    certificate: str,
    private_key: str,
    control_host_cert_name: str = "",
) -> dict[str, Any]:
    """A TLS (mutual auth) peer; if ``control_host_cert_name`` is given, :func:`command_acl`
    lets only the peer presenting that certificate common name put arm commands, and every
    TLS-authenticated peer do everything else tpc-hw needs."""
    for endpoint in (*listen, *connect):
        if not endpoint.startswith("tls/"):
            raise ConfigError(f"production endpoints must use tls/, got {endpoint!r}")
    tls = {
        "root_ca_certificate": root_ca_certificate,
        "listen_certificate": certificate,
        "listen_private_key": private_key,
        "connect_certificate": certificate,
        "connect_private_key": private_key,
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    extra: dict[str, Any] = {"transport": {"link": {"tx": {"lease": LEASE_MS, "keep_alive": 4},
                                                    "tls": tls}}}
    if control_host_cert_name:
        extra["access_control"] = command_acl(
            control={"cert_common_names": [control_host_cert_name]},
            peers={"link_protocols": ["tls"]},
        )
    return session_dict(listen=listen, connect=connect, extra=extra)


READ_RPCS: tuple[str, ...] = ("status", "config", "limits", "taxel_ids", "stop")
"""RPCs every authenticated peer may call (reads, and ``stop``: anyone may stop the arm)."""


def command_acl(*, control: dict[str, Any], peers: dict[str, Any]) -> dict[str, Any]:
    """A default-deny zenoh ACL for tpc-hw keys: the ``peers`` subject (e.g. every TLS link)
    may publish and read samples, accepted commands and owner notices, call the read-only RPCs
    and ``stop``, serve RPCs, hold and watch liveliness tokens and subscribe to commands; only
    the ``control`` subject (e.g. a certificate common name, or zids) may also *put* on
    ``tpc/*/*/cmd`` and call the state-changing RPCs (activate, deactivate, recover,
    calibrate_baseline, inject_fault). Subjects are zenoh subject tables
    (``cert_common_names``, ``zids``, ``interfaces``, ``link_protocols``, ``usernames``).
    Allow-only rules, so nothing depends on deny/allow precedence; ``**`` is not used because
    it never matches the ``@`` chunks.
    """
    def rule(rid: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
        return {"id": rid, "permission": "allow", "flows": ["ingress", "egress"],
                "messages": messages, "key_exprs": key_exprs}

    common = ["samples", "cmd_subscribe", "rpc_serve", "rpc_read", "liveliness"]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            rule("samples", ["put", "delete", "declare_subscriber"],
                 ["tpc/*/*/state", "tpc/*/*/cmd_accepted", "tpc/*/*/@session"]),
            rule("cmd_subscribe", ["declare_subscriber"], ["tpc/*/*/cmd"]),
            rule("rpc_serve", ["declare_queryable", "reply"], ["tpc/*/*/@rpc/*"]),
            rule("rpc_read", ["query"], [f"tpc/*/*/@rpc/{m}" for m in READ_RPCS]),
            rule("rpc_control", ["query"], ["tpc/*/*/@rpc/*"]),
            rule("liveliness", ["liveliness_token", "declare_liveliness_subscriber",
                                "liveliness_query"], ["tpc/*/*/@alive", "tpc/*/*/@client/*"]),
            rule("cmd_put", ["put"], ["tpc/*/*/cmd"]),
        ],
        "subjects": [{"id": "peers", **peers}, {"id": "control_host", **control}],
        "policies": [
            {"id": "lab", "rules": common, "subjects": ["peers"]},
            {"id": "control", "rules": [*common, "rpc_control", "cmd_put"],
             "subjects": ["control_host"]},
        ],
    }


def from_transport(transport: TransportConfig | None, *, listen: Sequence[str] = (),
                   connect: Sequence[str] = ()) -> dict[str, Any]:
    """The session dict for a rig's ``[transport]`` table (plain TCP or the TLS profile)."""
    if transport is None or not transport.tls:
        return session_dict(listen=listen, connect=connect)
    return production_config(
        listen=listen,
        connect=connect,
        root_ca_certificate=transport.root_ca_certificate,
        certificate=transport.certificate,
        private_key=transport.private_key,
        control_host_cert_name=transport.control_host_cert_name,
    )


_OPEN: list[Any] = []  # zenoh sessions cannot be weakly referenced; closed ones are pruned


def _close_all() -> None:
    # A session left open with Python callbacks keeps the interpreter from exiting (seen with
    # eclipse-zenoh 1.10); close whatever the program forgot.
    for session in list(_OPEN):
        with contextlib.suppress(Exception):
            if not session.is_closed():
                session.close()
    _OPEN.clear()


# zenoh-python runs Python callbacks on a non-daemon thread, which the interpreter joins at
# exit *before* atexit handlers run; threading's own pre-join hook closes sessions in time
# (the hook concurrent.futures uses), atexit is the fallback.
_register = getattr(threading, "_register_atexit", None)
if _register is not None:
    _register(_close_all)
else:  # pragma: no cover
    atexit.register(_close_all)


def open_session(conf: dict[str, Any]) -> Any:
    """Open a zenoh session from a config dict (imports zenoh lazily). Sessions still open at
    interpreter exit are closed by an ``atexit`` hook."""
    import zenoh

    try:
        config = zenoh.Config.from_json5(json.dumps(conf))
    except Exception as exc:  # zenoh raises its own ZError on a bad config
        raise ConfigError(f"invalid zenoh configuration: {exc}") from exc
    session = zenoh.open(config)
    _OPEN[:] = [x for x in _OPEN if not x.is_closed()]
    _OPEN.append(session)
    return session
