"""Zenoh access control enforced for real on loopback: only the control host may command.

The production profile identifies hosts by TLS certificate common name; here the same
:func:`command_acl` identifies them by zenoh id over plain TCP on 127.0.0.1, so the rules that
ship are the rules exercised.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.transport.servers import free_endpoint, sim_arm
from tests.waits import until
from tpc_hw.samples import Stamp, Status
from tpc_hw.transport import codec, keys
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice
from tpc_hw.transport.server import DeviceServer
from tpc_hw.transport.zenoh_config import command_acl, open_session, session_dict

pytestmark = pytest.mark.integration
RIG = "acl"
CONTROL_ZID, OTHER_ZID = "c0ffee01", "bad0bad0"


def test_only_the_control_host_can_put_arm_commands() -> None:
    ep = free_endpoint()
    acl = command_acl(control={"zids": [CONTROL_ZID]}, peers={"link_protocols": ["tcp"]})
    arm = sim_arm()
    server = DeviceServer(arm, rig=RIG, session_conf=session_dict(
        listen=[ep], extra={"access_control": acl}), watchdog_s=5.0).start()
    control_s = open_session(session_dict(connect=[ep], extra={"id": CONTROL_ZID}))
    other_s = open_session(session_dict(connect=[ep], extra={"id": OTHER_ZID}))
    cfg = RemoteConfig(protocol="arm", device="right_arm", rig=RIG, connect=(ep,),
                       open_timeout_s=10.0)
    control = RemoteDevice(cfg, session=control_s)
    other = RemoteDevice(cfg, session=other_s)
    pub = None
    try:
        control.open()  # samples, rpc and liveliness all pass the ACL
        other.open()
        assert until(lambda: other.read().stamp.status is Status.OK)
        control.activate()
        v = np.zeros(7)
        v[3] = 0.1
        control.send_velocity(v)
        assert until(lambda: server.commands >= 1)
        before = server.commands
        # the other host impersonates the owner: its puts never reach the daemon
        pub = other_s.declare_publisher(keys.cmd_key(RIG, "right_arm"))
        forged = codec.encode(codec.ArmCommand(Stamp(99, 0), "velocity", 2 * v))
        for _ in range(20):
            pub.put(forged, attachment=control.client_id.encode())
        control.send_velocity(v)  # a marker sent after the forged ones, same daemon link
        assert until(lambda: server.commands >= before + 1)
        time.sleep(0.3)
        assert server.commands == before + 1
        assert server.rejected.total == 0  # dropped by zenoh, never seen by the daemon
    finally:
        if pub is not None:
            pub.undeclare()
        other.close()
        control.close()
        other_s.close()
        control_s.close()
        server.stop()
