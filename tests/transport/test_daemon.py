"""Daemons for real: subprocesses killed with SIGKILL/SIGTERM, hostile input, lost clients.

Every wait is for an event, with a generous bound (:func:`tests.waits.until`); no assertion is
on a duration.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.transport.daemons import Daemon, write_rig
from tests.waits import until
from tpc_hw.errors import DeviceError, LifecycleError, StaleDataError
from tpc_hw.interfaces import State
from tpc_hw.samples import Status
from tpc_hw.transport import codec, keys
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice
from tpc_hw.transport.zenoh_config import open_session, session_dict

pytestmark = pytest.mark.integration
RIG = "itest"
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def arm_rig(tmp_path: Path) -> Path:
    # the sim arm's own watchdog is long, so the daemon's watchdog and liveliness are tested
    return write_rig(tmp_path, RIG, {
        "right_arm": {"backend": "sim.arm", "side": "right", "rate_hz": 200.0, "watchdog_s": 5.0},
        "imu": {"backend": "sim.imu"},
    })


@pytest.fixture
def daemon(arm_rig: Path) -> Iterator[Daemon]:
    with Daemon(arm_rig, ["right_arm", "imu"], extra=["--watchdog", "5.0"]) as d:
        d.wait_ready()
        yield d


def _remote(d: Daemon, protocol: str, device: str) -> RemoteDevice:
    cfg = RemoteConfig(protocol=protocol, device=device, rig=RIG,  # type: ignore[arg-type]
                       connect=(d.endpoint,), stale_after_s=0.2, open_timeout_s=30.0)
    return RemoteDevice(cfg).open()


def _moving(arm: RemoteDevice) -> bool:
    s = arm.read()
    return s.stamp.status is Status.OK and float(np.max(np.abs(s.dq))) > 0.02


def _driven(arm: RemoteDevice) -> bool:
    """One velocity command, then: is the arm moving? (polled until it is)"""
    arm.send_velocity(VEL)
    return _moving(arm)


def _still(arm: RemoteDevice) -> bool:
    s = arm.read()
    return s.stamp.status is Status.OK and float(np.max(np.abs(s.dq))) < 1e-2


VEL = np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])


def test_sigterm_shuts_down_cleanly_and_withdraws_the_token(daemon: Daemon) -> None:
    imu = _remote(daemon, "imu", "imu")
    try:
        assert until(lambda: imu.read().stamp.status is Status.OK)
        assert imu.daemon_alive
        assert daemon.terminate() == 128 + signal.SIGTERM
        assert until(lambda: not imu.daemon_alive)
        assert until(lambda: imu.read().stamp.status is Status.TIMEOUT)
        assert "stopped" in daemon.log()
    finally:
        imu.close()


def test_dead_daemon_reads_stale_then_recovers_and_the_arm_is_still(daemon: Daemon) -> None:
    arm = _remote(daemon, "arm", "right_arm")
    try:
        arm.activate()
        assert until(lambda: _driven(arm))
        daemon.kill()
        assert until(lambda: arm.read().stamp.status is Status.TIMEOUT)
        assert until(lambda: not arm.daemon_alive)  # its token's end may come after staleness
        with pytest.raises(DeviceError):
            arm.send_velocity(VEL)  # an active arm whose daemon died is a fault, not a no-op
        assert arm.state is State.ERROR
        daemon.start()
        daemon.wait_ready()
        assert until(lambda: arm.daemon_alive)
        arm.recover()
        assert until(lambda: arm.read().stamp.status is Status.OK)
        assert _still(arm)
        assert arm.remote_call("status")["state"] == "inactive"
    finally:
        arm.close()


def test_daemon_watchdog_stops_a_silent_stream(arm_rig: Path) -> None:
    with Daemon(arm_rig, ["right_arm"], extra=["--watchdog", "0.1"]) as d:
        d.wait_ready()
        arm = _remote(d, "arm", "right_arm")
        try:
            arm.activate()
            assert until(lambda: _driven(arm))
            # silence: the daemon's watchdog (0.1 s) stops the arm, not the device's (5 s)
            assert until(lambda: arm.remote_call("status")["watchdog_stops"] >= 1)
            assert until(lambda: _still(arm))
        finally:
            arm.close()


CLIENT = """
import sys, time, numpy as np
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice
arm = RemoteDevice(RemoteConfig(protocol="arm", device="right_arm", rig=sys.argv[2],
                                connect=(sys.argv[1],), open_timeout_s=10.0)).open()
arm.activate()
v = np.zeros(7); v[3] = 0.2
print("streaming", flush=True)
for _ in range(3000):
    arm.send_velocity(v)
    time.sleep(0.01)
"""


def test_killed_client_makes_the_daemon_stop_the_arm(daemon: Daemon) -> None:
    observer = _remote(daemon, "arm", "right_arm")
    client = subprocess.Popen([sys.executable, "-c", CLIENT, daemon.endpoint, RIG],
                              stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert client.stdout is not None
        assert client.stdout.readline().startswith("streaming")
        assert until(lambda: _moving(observer))
        os.kill(client.pid, signal.SIGKILL)
        client.wait(timeout=10)
        # the daemon watchdog (5 s) and the arm's (5 s) are long: this is liveliness
        assert until(lambda: observer.remote_call("status")["state"] == "inactive")
        assert until(lambda: _still(observer))
        assert observer.remote_call("status")["client_losses"] == 1
    finally:
        if client.poll() is None:
            client.kill()
            client.wait(timeout=10)
        observer.close()


def test_hostile_payloads_are_counted_and_the_daemon_keeps_serving(daemon: Daemon) -> None:
    arm = _remote(daemon, "arm", "right_arm")
    s = open_session(session_dict(connect=[daemon.endpoint]))
    try:
        arm.activate()
        pub = s.declare_publisher(keys.cmd_key(RIG, "right_arm"))
        good = codec.encode(codec.ArmCommand(arm.read().stamp, "velocity", VEL))
        for junk in (b"", b"garbage", good[:-3], good[:4] + b"\x09" + good[5:], good + b"!"):
            pub.put(junk, attachment=arm.client_id.encode())
        pub.put(good, attachment=b"stranger")  # well formed, but not the owner
        for bad in (b"{not json", b"[1, 2]"):
            for reply in s.get(keys.rpc_key(RIG, "right_arm", "status"), payload=bad, timeout=2):
                assert reply.ok is not None
        assert until(lambda: arm.remote_call("status")["rejected"] >= 8)
        status = arm.remote_call("status")
        assert status["state"] == "active" and status["commands"] == 0
        assert "refused" in status["last_command_error"]
        assert daemon.alive
        assert until(lambda: arm.read().stamp.status is Status.OK)
        arm.send_velocity(VEL)
        assert until(lambda: arm.remote_call("status")["commands"] >= 1)
        pub.undeclare()
    finally:
        s.close()
        arm.close()


def test_second_client_cannot_take_over_an_active_arm(daemon: Daemon) -> None:
    a = _remote(daemon, "arm", "right_arm")
    b = _remote(daemon, "arm", "right_arm")
    try:
        a.activate()
        with pytest.raises(LifecycleError, match="already active"):
            b.activate()
        a.deactivate()
        b.activate()
        assert b.remote_call("status")["owner"] == b.client_id
    finally:
        a.close()
        b.close()


def test_open_without_daemon_times_out_with_a_clear_error() -> None:
    from tpc_hw.errors import DeviceTimeoutError
    from tpc_hw.transport.zenoh_config import free_port

    cfg = RemoteConfig(protocol="imu", device="imu", rig=RIG,
                       connect=(f"tcp/127.0.0.1:{free_port()}",), open_timeout_s=0.3)
    with pytest.raises(DeviceTimeoutError, match="no daemon"):
        RemoteDevice(cfg).open()


def test_corrupt_samples_are_rejected_on_read_and_the_last_good_one_stays(daemon: Daemon) -> None:
    # the forger shares the proxy's session (delivery is local), so it needs no route
    s = open_session(session_dict(connect=[daemon.endpoint]))
    cfg = RemoteConfig(protocol="imu", device="imu", rig=RIG, connect=(daemon.endpoint,),
                       open_timeout_s=10.0)
    imu = RemoteDevice(cfg, session=s).open()
    try:
        assert until(lambda: imu.read().stamp.status is Status.OK)
        daemon.freeze()  # no genuine samples from now on...
        seen = [imu.read().stamp.seq]

        def settled() -> bool:  # ...once those already on their way have arrived
            time.sleep(0.2)
            seen.append(imu.read().stamp.seq)
            return seen[-1] == seen[-2]

        assert until(settled)
        good = imu.read()
        pub = s.declare_publisher(keys.state_key(RIG, "imu"))
        forged = bytearray(codec.encode(good))
        forged[codec.HEADER.size] = 99  # valid header, unknown dtype code in the first field
        before = imu.rejected.total
        pub.put(bytes(forged))
        pub.put(b"TPCH garbage")
        # the garbage fails the header check on arrival, the forged body fails on read
        assert until(lambda: imu.rejected.total >= before + 1)
        assert until(lambda: (imu.read(), imu.rejected.total >= before + 2)[1])
        after = imu.read()
        assert after.stamp.seq == good.stamp.seq
        assert np.array_equal(after.quat, good.quat)
        pub.undeclare()
    finally:
        daemon.thaw()
        imu.close()
        s.close()


def test_a_sensor_proxy_recovers_by_itself_when_its_daemon_returns(daemon: Daemon) -> None:
    imu = _remote(daemon, "imu", "imu")
    try:
        assert until(lambda: imu.read().stamp.status is Status.OK)
        daemon.kill()
        assert until(lambda: imu.read().stamp.status is Status.TIMEOUT)
        with pytest.raises(StaleDataError):
            imu.read_latest(10.0)  # stale by liveliness, whatever the age
        daemon.start()
        daemon.wait_ready()
        assert until(lambda: imu.read().stamp.status is Status.OK, 10.0)
        assert imu.state is State.INACTIVE  # no fault, no recover() needed
        imu.read_latest(1.0)
    finally:
        imu.close()
