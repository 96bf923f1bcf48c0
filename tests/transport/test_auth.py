"""Session proofs: the owner's commands and RPCs verify, anything altered, replayed or signed
with another secret does not."""

from __future__ import annotations

import pytest

from tpc_hw.transport.auth import ClientSession, NotOwnerError, OwnerSession


def _pair() -> tuple[OwnerSession, ClientSession]:
    owner = OwnerSession("c1")
    return owner, ClientSession(owner.session_id, owner.secret)


def test_commands_verify_once_and_in_order() -> None:
    owner, client = _pair()
    a1 = client.sign_command(b"one")
    a2 = client.sign_command(b"two")
    owner.verify_command(b"one", a1)
    owner.verify_command(b"two", a2)
    with pytest.raises(NotOwnerError, match="replayed"):
        owner.verify_command(b"two", a2)
    with pytest.raises(NotOwnerError, match="replayed"):
        owner.verify_command(b"one", a1)  # an older one, too
    a3 = client.sign_command(b"three")
    with pytest.raises(NotOwnerError, match="MAC"):
        owner.verify_command(b"thrEe", a3)  # payload altered
    owner.verify_command(b"three", a3)  # a refused forgery did not consume the sequence


def test_a_public_session_id_is_not_enough() -> None:
    owner, _ = _pair()
    guess = ClientSession(owner.session_id, bytes(32))
    with pytest.raises(NotOwnerError, match="MAC"):
        owner.verify_command(b"x", guess.sign_command(b"x"))
    with pytest.raises(NotOwnerError, match="MAC"):
        owner.verify_rpc("deactivate", guess.sign_rpc("deactivate", {}))
    with pytest.raises(NotOwnerError, match="proof"):
        owner.verify_command(b"x", b"c1")  # the old label: the client id as attachment
    other, _ = _pair()
    with pytest.raises(NotOwnerError, match="session"):
        owner.verify_command(b"x", ClientSession(other.session_id, other.secret)
                             .sign_command(b"x"))


def test_rpcs_bind_method_and_arguments() -> None:
    owner, client = _pair()
    args = client.sign_rpc("calibrate_baseline", {"duration_s": 1.0})
    with pytest.raises(NotOwnerError, match="MAC"):
        owner.verify_rpc("calibrate_baseline", {**args, "duration_s": 9.0})
    with pytest.raises(NotOwnerError, match="MAC"):
        owner.verify_rpc("deactivate", args)
    owner.verify_rpc("calibrate_baseline", args)
    with pytest.raises(NotOwnerError, match="replayed"):
        owner.verify_rpc("calibrate_baseline", args)
    with pytest.raises(NotOwnerError, match="proof"):
        owner.verify_rpc("recover", {})


def test_notices_verify_only_with_the_session_secret() -> None:
    owner, client = _pair()
    body = owner.sign_notice({"event": "ended", "reason": "deactivate requested"})
    assert client.verify_notice(body)
    assert not client.verify_notice({**body, "reason": "forged"})
    assert not client.verify_notice({"event": "ended", "session": owner.session_id, "mac": ""})
