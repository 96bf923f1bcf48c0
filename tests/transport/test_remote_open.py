"""A remote proxy's ``open()`` returns with the daemon's liveliness known, even when the daemon
declares its token late (a busy host): the proxy then neither skips ``deactivate`` (which left
the daemon owned, so the next ``activate`` was refused) nor takes the daemon for gone."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from tpc_hw.clock import MonotonicClock
from tpc_hw.interfaces import State
from tpc_hw.sim_backends.skin import SimSkin, SimSkinConfig
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice
from tpc_hw.transport.server import DeviceServer
from tpc_hw.transport.zenoh_config import free_port, open_session, session_dict

pytestmark = pytest.mark.integration
RIG = "late"
DELAY_S = 1.0


class _LateTokens:
    """A zenoh session whose liveliness tokens are declared ``DELAY_S`` after being asked
    for (everything else is the session's own)."""

    def __init__(self, session: Any) -> None:
        self._session = session

    def __getattr__(self, name: str) -> Any:
        return getattr(self._session, name)

    def liveliness(self) -> Any:
        return _LateLiveliness(self._session.liveliness())


class _LateLiveliness:
    def __init__(self, liveliness: Any) -> None:
        self._liveliness = liveliness

    def __getattr__(self, name: str) -> Any:
        return getattr(self._liveliness, name)

    def declare_token(self, key: str) -> Any:
        time.sleep(DELAY_S)
        return self._liveliness.declare_token(key)


def test_open_waits_for_a_late_liveliness_token_and_deactivate_reaches_the_daemon() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(session_dict(listen=[ep]))
    skin = SimSkin(SimSkinConfig(), clock=MonotonicClock(), name="skin")
    server = DeviceServer(skin, rig=RIG, session=_LateTokens(session))
    # the queryables answer at once; the token comes DELAY_S later (start() blocks till then)
    starting = threading.Thread(target=server.start, name="late-daemon", daemon=True)
    starting.start()
    proxy = RemoteDevice(RemoteConfig(protocol="skin", device="skin", rig=RIG, connect=(ep,),
                                      open_timeout_s=20.0, rpc_timeout_s=10.0))
    try:
        proxy.open()
        assert proxy.daemon_alive
        proxy.activate()
        proxy.deactivate()
        assert server.status()["session"] is None  # the daemon heard the deactivate
        proxy.activate()  # and so takes this client again
        assert proxy.state is State.ACTIVE
    finally:
        proxy.close()
        starting.join(timeout=DELAY_S + 10.0)
        server.stop()
        session.close()
