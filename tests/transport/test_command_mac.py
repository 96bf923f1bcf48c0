"""The owner sessions' precomputed command MAC is HMAC-SHA256 exactly (RFC 2104, as
:func:`hmac.digest` computes it) for any secret, session id, sequence number and payload, and
a session whose secret differs by one bit is refused."""

from __future__ import annotations

import hashlib
import hmac

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.transport.auth import (
    ClientSession,
    CommandMac,
    NotOwnerError,
    OwnerSession,
    command_mac,
)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.text(max_size=20), st.integers(0, 2**64 - 1),
       st.binary(max_size=3000))
def test_the_precomputed_mac_is_hmac_sha256(secret: bytes, sid: str, seq: int,
                                            payload: bytes) -> None:
    mac = CommandMac(secret, sid)
    want = hmac.new(secret, b"tpc-hw/cmd\0" + sid.encode() + seq.to_bytes(8, "little")
                    + payload, hashlib.sha256).digest()
    assert mac(seq, payload) == want == command_mac(secret, sid, seq, payload)
    assert mac(seq, payload) == want  # the stored states are copied, never consumed


def test_a_one_bit_different_secret_is_refused() -> None:
    owner = OwnerSession("c1")
    forged = bytearray(owner.secret)
    forged[0] ^= 1
    attachment = ClientSession(owner.session_id, bytes(forged)).sign_command(b"payload")
    with pytest.raises(NotOwnerError, match="wrong MAC"):
        owner.verify_command(b"payload", attachment)
    owner.verify_command(b"payload", ClientSession(owner.session_id, owner.secret)
                         .sign_command(b"payload"))
