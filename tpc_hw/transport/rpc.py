"""JSON request/reply bodies of the daemon queryables (``tpc/<rig>/<device>/@rpc/<method>``).

RPC bodies are small, rare and schema-less (status dicts, configs), so they are UTF-8 JSON, not
the binary sample codec; nothing is ever unpickled. A reply is ``{"ok": true, "result": ...}``
or ``{"ok": false, "error": "<DeviceError subclass name>", "message": "..."}``; the client turns
the latter back into the same exception class (unknown names become :class:`DeviceError`).
"""

from __future__ import annotations

import dataclasses
import enum
import json
from typing import Any

import numpy as np

from tpc_hw import errors
from tpc_hw.errors import DeviceError, ProtocolError
from tpc_hw.transport.auth import NotOwnerError

_TRANSPORT_ERRORS: dict[str, type] = {"NotOwnerError": NotOwnerError}

MAX_RPC_BYTES = 1 << 20


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, enum.Enum):
        return obj.value
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    return str(obj)


def dumps(obj: Any) -> bytes:
    return json.dumps(obj, default=_default).encode()


def loads(payload: bytes | None) -> Any:
    """Parse a JSON body; ProtocolError on garbage (never anything but plain JSON values)."""
    if not payload:
        return {}
    if len(payload) > MAX_RPC_BYTES:
        raise ProtocolError(f"rpc body of {len(payload)} bytes exceeds {MAX_RPC_BYTES}")
    try:
        return json.loads(payload.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProtocolError(f"rpc body is not JSON: {exc}") from exc


def ok(result: Any = None) -> bytes:
    return dumps({"ok": True, "result": result})


def error(exc: BaseException) -> bytes:
    return dumps({"ok": False, "error": type(exc).__name__, "message": str(exc)})


def unwrap(body: Any, where: str) -> Any:
    """The result of a reply body, or raise the daemon's error as the same DeviceError class."""
    if not isinstance(body, dict) or "ok" not in body:
        raise ProtocolError(f"{where}: malformed rpc reply {body!r:.200}")
    if body["ok"]:
        return body.get("result")
    name = str(body.get("error", ""))
    cls = _TRANSPORT_ERRORS.get(name) or getattr(errors, name, None)
    if not (isinstance(cls, type) and issubclass(cls, DeviceError)):
        cls = DeviceError
    raise cls(f"{where}: {body.get('message', '')}")
