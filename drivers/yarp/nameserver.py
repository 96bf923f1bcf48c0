"""YARP name-server client (text protocol): where is a port?

The name server is the port ``/root`` (default TCP 10000). The client sends the legacy one-shot
form ``NAME_SERVER query /port\\n`` on a fresh connection, exactly as libYARP's
``NameClient::query``; the server answers ``registration name /port ip A port N type tcp``
lines, ``*** end of message``, and closes (doc/name_server.dox). An unknown port answers only
the terminator. The host and port of the name server come from our configuration: never from
YARP's multicast discovery (224.2.1.1), which this client does not implement on purpose.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

from tpc_hw.errors import DeviceIOError, DeviceTimeoutError, ProtocolError

END = "*** end of message"
MAX_REPLY = 64 * 1024


@dataclass(frozen=True, slots=True)
class Contact:
    """Where a port listens: ``host``, TCP ``port``, ``carrier`` as registered."""

    name: str
    host: str
    port: int
    carrier: str


def query_request(port_name: str) -> bytes:
    if not port_name.startswith("/") or any(c.isspace() for c in port_name):
        raise ValueError(f"a YARP port name starts with '/' and has no spaces, got {port_name!r}")
    return f"NAME_SERVER query {port_name}\n".encode("ascii")


def parse_query_reply(text: str, port_name: str) -> Contact | None:
    """The contact in a ``query`` reply, ``None`` if the port is not registered."""
    if END not in text:
        raise ProtocolError(f"yarp name server: reply without terminator: {text[:80]!r}")
    for line in text.splitlines():
        words = line.split()
        if len(words) >= 9 and words[0] == "registration" and words[1] == "name":
            fields = dict(zip(words[3::2], words[4::2], strict=False))
            if words[2] != port_name:
                continue
            try:
                return Contact(words[2], fields["ip"], int(fields["port"]), fields["type"])
            except (KeyError, ValueError) as exc:
                raise ProtocolError(f"yarp name server: malformed registration {line!r}") from exc
    return None


def query(host: str, port: int, port_name: str, timeout_s: float = 1.0) -> Contact:
    """Ask the name server at ``host:port`` where ``port_name`` is.

    DeviceIOError if the name server is unreachable or the port unknown, DeviceTimeoutError if
    it does not answer in time, ProtocolError if the answer is malformed.
    """
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.sendall(query_request(port_name))
            chunks: list[bytes] = []
            size = 0
            while size < MAX_REPLY:
                data = sock.recv(4096)
                if not data:
                    break
                chunks.append(data)
                size += len(data)
                if END.encode() in b"".join(chunks[-2:]):
                    break
    except TimeoutError as exc:
        raise DeviceTimeoutError(
            f"yarp name server {host}:{port}: no answer in {timeout_s} s") from exc
    except OSError as exc:
        raise DeviceIOError(f"yarp name server {host}:{port}: {exc.strerror or exc}") from exc
    contact = parse_query_reply(b"".join(chunks).decode("latin-1"), port_name)
    if contact is None:
        raise DeviceIOError(f"yarp name server {host}:{port}: port {port_name} is not registered")
    return contact
