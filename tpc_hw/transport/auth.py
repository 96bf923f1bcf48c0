"""Owner sessions: a per-activation secret and an HMAC-SHA256 on every command and lifecycle RPC.

``activate`` on a daemon opens a *session*: the daemon draws a session id (public: ``status``
shows it) and a 32-byte secret (random, :func:`secrets.token_bytes`) that goes back only in the
reply to that ``activate`` query and is never returned by ``status`` or anything else. From then
on the owner proves itself on every message:

* an arm command carries the zenoh attachment ``b"A1" + session id (16 ASCII) + seq (u64 LE) +
  HMAC-SHA256(secret, b"tpc-hw/cmd\\0" + session id + seq + payload)`` (58 bytes);
* a notice of the daemon to an owner (on ``.../@session``: session ended, command of an ended
  session refused) carries HMAC-SHA256(secret, ...) too, so nobody else can end a session by
  telling its owner it ended;
* a state-changing RPC (activate while owned, deactivate, recover, calibrate_baseline,
  inject_fault) carries ``"auth": {"session", "seq", "mac"}`` in its JSON arguments, the MAC
  over ``b"tpc-hw/rpc\\0" + method + "\\0" + session id + seq + canonical JSON of the other
  arguments``.

The daemon checks the MAC in constant time (:func:`hmac.compare_digest`) and that ``seq`` is
strictly above the last one it accepted from that session (commands and RPCs count separately),
so a captured message cannot be replayed. ``stop`` needs no proof: any peer may stop the arm.

Why by hand: the cryptography is the standard library's (``hmac``, ``hashlib``: HMAC-SHA256,
``secrets``); what is written here is the framing of the signed bytes, and for commands (one
per control cycle) the HMAC of RFC 2104 over ``hashlib.sha256`` with its two padded-key states
computed once per session (:class:`CommandMac`): the same MAC as :func:`hmac.digest` (tested)
at about half the CPU, since OpenSSL 3 sets up its HMAC afresh on every call.

Zenoh's own authentication (TLS certificates, ACL) says *which host* may put on a key, not
which session of a client owns the arm; this layer adds the latter and works over any link.
Over plain TCP a peer that can *sniff* the link can read the secret in the activate reply: see
``docs/transport.md`` (threat model) for why production links are TLS.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
import struct
import threading
from dataclasses import dataclass, field
from typing import Any

from tpc_hw.errors import LifecycleError

SECRET_BYTES = 32
SESSION_ID_CHARS = 16
ATTACHMENT = struct.Struct(f"<2s{SESSION_ID_CHARS}sQ32s")
ATTACHMENT_MAGIC = b"A1"
_CMD_DOMAIN = b"tpc-hw/cmd\0"
_RPC_DOMAIN = b"tpc-hw/rpc\0"
_NOTICE_DOMAIN = b"tpc-hw/notice\0"


class NotOwnerError(LifecycleError):
    """This client does not own the device: another session owns it, the daemon ended this
    client's session (deactivated, client lost, fault), or the proof (MAC, sequence) failed."""


def _canonical(args: dict[str, Any]) -> bytes:
    body = {k: v for k, v in args.items() if k != "auth"}
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


def command_mac(secret: bytes, session_id: str, seq: int, payload: bytes) -> bytes:
    """The MAC of an arm command (the definition; sessions compute it with a CommandMac)."""
    msg = _CMD_DOMAIN + session_id.encode() + seq.to_bytes(8, "little") + payload
    return hmac.digest(secret, msg, "sha256")


_BLOCK = 64  # SHA-256's block size (bytes)
_IPAD = bytes(x ^ 0x36 for x in range(256))
_OPAD = bytes(x ^ 0x5C for x in range(256))


class CommandMac:
    """:func:`command_mac` under one session's secret and id: the SHA-256 states of the inner
    padded key (followed by the domain and the session id) and of the outer padded key are
    computed once; each command then costs one copy, update and digest of each (RFC 2104)."""

    __slots__ = ("_inner", "_outer")

    def __init__(self, secret: bytes, session_id: str) -> None:
        key = hashlib.sha256(secret).digest() if len(secret) > _BLOCK else secret
        key = key.ljust(_BLOCK, b"\0")
        self._inner = hashlib.sha256(key.translate(_IPAD))
        self._inner.update(_CMD_DOMAIN + session_id.encode())
        self._outer = hashlib.sha256(key.translate(_OPAD))

    def __call__(self, seq: int, payload: bytes) -> bytes:
        inner = self._inner.copy()
        inner.update(seq.to_bytes(8, "little") + payload)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()


def rpc_mac(secret: bytes, session_id: str, seq: int, method: str, args: dict[str, Any]) -> bytes:
    msg = (_RPC_DOMAIN + method.encode() + b"\0" + session_id.encode()
           + seq.to_bytes(8, "little") + _canonical(args))
    return hmac.digest(secret, msg, "sha256")


def notice_mac(secret: bytes, body: dict[str, Any]) -> bytes:
    """The MAC a daemon puts on a notice to an owner (``body`` without ``mac``)."""
    msg = _NOTICE_DOMAIN + json.dumps({k: v for k, v in body.items() if k != "mac"},
                                      sort_keys=True, separators=(",", ":")).encode()
    return hmac.digest(secret, msg, "sha256")


def attachment_session(attachment: bytes | None) -> str:
    """The session id an attachment claims ("" if it is not a session attachment)."""
    if attachment is None or len(attachment) != ATTACHMENT.size:
        return ""
    magic, sid, _seq, _mac = ATTACHMENT.unpack(attachment)
    return sid.decode("ascii", "replace") if magic == ATTACHMENT_MAGIC else ""


@dataclass
class ClientSession:
    """The owner's side: signs commands and RPCs (thread-safe counters)."""

    session_id: str
    secret: bytes = field(repr=False)
    _cmd_seq: int = 0
    _rpc_seq: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _mac: CommandMac = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._mac = CommandMac(self.secret, self.session_id)

    def sign_command(self, payload: bytes) -> bytes:
        """The zenoh attachment proving ``payload`` comes from this session."""
        with self._lock:
            self._cmd_seq += 1
            seq = self._cmd_seq
        mac = self._mac(seq, payload)
        return ATTACHMENT.pack(ATTACHMENT_MAGIC, self.session_id.encode(), seq, mac)

    def verify_notice(self, body: dict[str, Any]) -> bool:
        """Whether a daemon notice is for this session and carries the daemon's MAC (a forged
        notice on the open ``@session`` key must not end anybody's session)."""
        if body.get("session") != self.session_id:
            return False
        try:
            got = bytes.fromhex(str(body.get("mac", "")))
        except ValueError:
            return False
        return hmac.compare_digest(got, notice_mac(self.secret, body))

    def sign_rpc(self, method: str, args: dict[str, Any]) -> dict[str, Any]:
        """``args`` plus the ``auth`` entry for ``method``."""
        with self._lock:
            self._rpc_seq += 1
            seq = self._rpc_seq
        mac = rpc_mac(self.secret, self.session_id, seq, method, args)
        return {**args, "auth": {"session": self.session_id, "seq": seq, "mac": mac.hex()}}


@dataclass
class OwnerSession:
    """The daemon's side of a session: who owns the device and the last accepted counters."""

    client: str
    token: str = ""
    """The name of the client's liveliness token for this session (``@client/<token>``); a
    fresh one per activation, so a late DELETE of an earlier token cannot end this session."""
    session_id: str = field(default_factory=lambda: secrets.token_hex(SESSION_ID_CHARS // 2))
    secret: bytes = field(default_factory=lambda: secrets.token_bytes(SECRET_BYTES), repr=False)
    last_cmd_seq: int = 0
    last_rpc_seq: int = 0
    _mac: CommandMac = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._mac = CommandMac(self.secret, self.session_id)

    def sign_notice(self, body: dict[str, Any]) -> dict[str, Any]:
        body = {**body, "session": self.session_id}
        return {**body, "mac": notice_mac(self.secret, body).hex()}

    def verify_command(self, payload: bytes, attachment: bytes | None) -> None:
        """Raise NotOwnerError unless ``attachment`` proves ``payload`` is this session's and
        newer than every command accepted so far."""
        if attachment is None or len(attachment) != ATTACHMENT.size:
            raise NotOwnerError("command without a session proof")
        magic, sid, seq, mac = ATTACHMENT.unpack(attachment)
        if magic != ATTACHMENT_MAGIC or sid != self.session_id.encode():
            raise NotOwnerError(f"command from session {sid.decode('ascii', 'replace')!r}, "
                                f"the owner is session {self.session_id!r}")
        want = self._mac(seq, payload)
        if not hmac.compare_digest(mac, want):
            raise NotOwnerError("command with a wrong MAC")
        if seq <= self.last_cmd_seq:
            raise NotOwnerError(f"replayed command (seq {seq} <= {self.last_cmd_seq})")
        self.last_cmd_seq = seq

    def verify_rpc(self, method: str, args: dict[str, Any]) -> None:
        """Raise NotOwnerError unless ``args["auth"]`` proves this call is the owner's."""
        auth = args.get("auth")
        if not isinstance(auth, dict):
            raise NotOwnerError(f"{method} needs the owner's session proof "
                                f"(owned by client {self.client!r})")
        sid, seq, mac = auth.get("session"), auth.get("seq"), auth.get("mac")
        if sid != self.session_id:
            raise NotOwnerError(f"{method} from session {sid!r}, the owner is session "
                                f"{self.session_id!r} (client {self.client!r})")
        if not isinstance(seq, int) or isinstance(seq, bool) or not 0 < seq < 1 << 63:
            raise NotOwnerError(f"{method}: bad sequence number {seq!r}")
        try:
            got = bytes.fromhex(str(mac))
        except ValueError:
            raise NotOwnerError(f"{method}: MAC is not hex") from None
        if not hmac.compare_digest(got, rpc_mac(self.secret, self.session_id, seq, method, args)):
            raise NotOwnerError(f"{method} with a wrong MAC")
        if seq <= self.last_rpc_seq:
            raise NotOwnerError(f"{method}: replayed call (seq {seq} <= {self.last_rpc_seq})")
        self.last_rpc_seq = seq
