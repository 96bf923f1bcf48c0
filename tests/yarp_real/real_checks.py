"""``icub.yarp`` against the real YARP 3.5.0 controlBoard_nws_yarp + fakeMotionControl.

Not collected by a plain ``pytest`` run (no ``test_`` prefix): test_real_yarp.py runs it inside
a loopback-only network namespace together with the contract suite. Waits are bounded polls.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import pytest

from tests.contract.harnesses.yarp import PREFIX, _real_peer
from tests.yarp_real.peer import NS_PORT
from tpc_hw.drivers.yarp.bottle import vocab
from tpc_hw.drivers.yarp.controlboard import IcubYarpArm, IcubYarpArmConfig


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached within the bound")
        time.sleep(0.01)


@pytest.fixture(autouse=True)
def _peer() -> None:
    _real_peer()  # started once per process, stopped at exit


@pytest.fixture
def dev() -> IcubYarpArm:
    arm = IcubYarpArm(IcubYarpArmConfig(name_server=f"127.0.0.1:{NS_PORT}", prefix=PREFIX))
    arm.open()
    wait_for(lambda: arm.read().stamp.ok)
    yield arm
    arm.close()


def encoders_deg(arm: IcubYarpArm) -> list[float]:
    reply = arm.rpc([vocab("get"), vocab("encs")])
    assert reply[0] == vocab("is") and reply[-1] == vocab("ok"), reply
    return list(reply[2])


def test_350_fake_limits_fall_back_for_llim_and_come_from_vlim() -> None:
    with IcubYarpArm(IcubYarpArmConfig(name_server=f"127.0.0.1:{NS_PORT}", prefix=PREFIX)) as a:
        assert all(s == "q:config dq:peer" for s in a.peer_limit_sources)
        np.testing.assert_allclose(a.limits.dq_max, math.radians(50.0))  # [vlim] 0.0 50.0


def test_velocity_stream_moves_one_arm_joint_and_not_the_hand(dev: IcubYarpArm) -> None:
    dev.activate()
    reply = dev.rpc([vocab("get"), vocab("icmd"), vocab("cmds")])
    assert reply[2][:7] == [vocab("vel")] * 7 and vocab("vel") not in reply[2][7:]
    hand = encoders_deg(dev)[7:]
    q0 = dev.read().q.copy()
    v = np.zeros(7)
    v[1] = 0.2
    t_end = time.monotonic() + 0.4
    while time.monotonic() < t_end:
        dev.send_velocity(v)
        time.sleep(0.02)
    s = dev.read()
    assert abs(s.dq[1] - 0.2) < 0.1, s.dq  # dq from host receive times: jitter under load
    assert s.q[1] - q0[1] > 0.04
    assert np.all(np.abs(np.delete(s.q - q0, 1)) < 1e-9)
    assert encoders_deg(dev)[7:] == hand


def test_watchdog_stops_the_real_board(dev: IcubYarpArm) -> None:
    dev.activate()
    v = np.zeros(7)
    v[2] = 0.15
    dev.send_velocity(v)  # once; the driver refreshes it past the fake's 0.1 s timeout
    wait_for(lambda: dev.watchdog_trips == 1)
    wait_for(lambda: abs(dev.read().dq[2]) < 1e-6)
    q1 = dev.read().q[2]
    reply = dev.rpc([vocab("get"), vocab("vmos")])
    assert reply[2][2] == 0.0
    assert q1 > 0.5 * 0.15 * dev.watchdog_s  # it moved for about watchdog_s, not 0.1 s


def test_position_direct_on_the_real_board(dev: IcubYarpArm) -> None:
    dev.activate()
    lim = dev.limits
    # bring every joint inside the model limits first (the fake starts at 0 deg)
    for _ in range(400):
        q = dev.read().q
        err = np.clip(q, lim.q_min + 0.02, lim.q_max - 0.02) - q
        if np.all(np.abs(err) < 1e-3):
            break
        dev.send_velocity(np.clip(5.0 * err, -0.8 * lim.dq_max, 0.8 * lim.dq_max))
        time.sleep(0.02)
    dev.send_velocity(np.zeros(7))
    target = np.clip(dev.read().q, lim.q_min + 0.02, lim.q_max - 0.02)
    target[4] += 0.05
    dev.send_position(target)
    wait_for(lambda: abs(dev.read().q[4] - target[4]) < 1e-3)


def test_legacy_controlboardwrapper2_as_on_the_real_icub() -> None:
    """robots-configuration's iCub arm wrappers are ``controlboardwrapper2`` (reference 11)."""
    from tests.yarp_real.peer import terminate

    peer = _real_peer()
    proc = peer.spawn_board("controlboardwrapper2", "/icubSim/left_arm")
    try:
        cfg = IcubYarpArmConfig(name_server=f"127.0.0.1:{NS_PORT}", prefix="/icubSim/left_arm",
                                side="left", client_name="/tpc_hw/left")
        with IcubYarpArm(cfg) as arm:
            wait_for(lambda: arm.read().stamp.ok)
            assert arm.joint_names[0] == "l_shoulder_pitch"
            arm.activate()
            q0 = arm.read().q.copy()
            v = np.zeros(7)
            v[0] = -0.2
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                arm.send_velocity(v)
                time.sleep(0.02)
            wait_for(lambda: q0[0] - arm.read().q[0] > 0.03)
            arm.stop()
    finally:
        terminate(proc)
