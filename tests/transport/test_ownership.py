"""Only the owner moves the arm (issue 12 findings 2, 3, 4, 7), for real over loopback zenoh.

A daemon (:class:`DeviceServer` on a sim device, in this process so its counters can be read)
listens on ``tcp/127.0.0.1:<free port>``; the owner and the stranger are proxies or raw
sessions of their own, as other hosts would be. Every wait is bounded; nothing asserts a
duration.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.transport.servers import free_endpoint, served, sim_arm
from tests.waits import until
from tpc_hw.clock import MonotonicClock
from tpc_hw.errors import DeviceError
from tpc_hw.interfaces import State
from tpc_hw.recording.reader import RecordingReader
from tpc_hw.recording.writer import Recorder, StreamRecorder
from tpc_hw.samples import Stamp, Status
from tpc_hw.sim_backends.skin import SimSkin, SimSkinConfig
from tpc_hw.transport import auth, codec, keys, rpc
from tpc_hw.transport.auth import NotOwnerError
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice
from tpc_hw.transport.server import DeviceServer
from tpc_hw.transport.zenoh_config import open_session, session_dict

pytestmark = pytest.mark.integration
RIG = "own"
VEL = np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])


@pytest.fixture
def arm_server() -> Iterator[tuple[DeviceServer, str]]:
    ep = free_endpoint()
    with served(sim_arm(), RIG, session_dict(listen=[ep]), watchdog_s=5.0) as server:
        yield server, ep


def _proxy(ep: str, protocol: str = "arm", device: str = "right_arm") -> RemoteDevice:
    cfg = RemoteConfig(protocol=protocol, device=device, rig=RIG,  # type: ignore[arg-type]
                       connect=(ep,), open_timeout_s=10.0)
    return RemoteDevice(cfg).open()


def _query(session: object, method: str, args: dict) -> dict:
    for reply in session.get(keys.rpc_key(RIG, "right_arm", method),  # type: ignore[attr-defined]
                             payload=rpc.dumps(args), timeout=3.0):
        if reply.ok is not None:
            return rpc.loads(reply.ok.payload.to_bytes())
    raise AssertionError(f"no reply to {method}")


def test_a_stranger_who_knows_the_owner_id_cannot_move_the_arm(arm_server) -> None:
    """Finding 2: ``status`` tells everyone the owner's id; a command labelled with it (or with
    the public session id and a made-up MAC) must not move the arm."""
    server, ep = arm_server
    owner = _proxy(ep)
    stranger = open_session(session_dict(connect=[ep]))
    pub = None
    try:
        owner.activate()
        owner.send_velocity(0 * VEL)
        assert until(lambda: server.commands >= 1)
        status = _query(stranger, "status", {})["result"]  # what any peer can learn
        assert status["owner"] == owner.client_id
        pub = stranger.declare_publisher(keys.cmd_key(RIG, "right_arm"))
        forged = codec.encode(codec.ArmCommand(Stamp(99, 0), "velocity", 2.5 * VEL))
        sid = str(status.get("session") or "0" * auth.SESSION_ID_CHARS)
        fake_mac = auth.ATTACHMENT.pack(auth.ATTACHMENT_MAGIC, sid.encode(), 10**6, bytes(32))
        before = server.commands
        for _ in range(50):
            pub.put(forged, attachment=owner.client_id.encode())
            pub.put(forged, attachment=fake_mac)
        assert until(lambda: server.rejected.total >= 100)  # every forged one seen, refused
        owner.send_velocity(0 * VEL)
        assert until(lambda: server.commands >= before + 1)
        assert server.commands == before + 1
        assert float(np.max(np.abs(server.device.commanded_velocity))) == 0.0
        assert owner.state is State.ACTIVE
        assert status["session"] == owner.session_id  # public, and useless without the secret
        assert owner._owner_session is not None
        assert owner._owner_session.secret.hex() not in json.dumps(status)  # never public
    finally:
        if pub is not None:
            pub.undeclare()
        stranger.close()
        owner.close()


def test_a_stranger_can_neither_deactivate_nor_take_over_and_stop_stays_open(arm_server
                                                                             ) -> None:
    """Finding 3: deactivate/activate by another peer were accepted and the owner was cut off
    silently. Now they are refused and the owner keeps commanding; anyone may still stop."""
    server, ep = arm_server
    owner = _proxy(ep)
    other = _proxy(ep)
    raw = open_session(session_dict(connect=[ep]))
    try:
        owner.activate()
        for method, args in (("deactivate", {}), ("activate", {"client": owner.client_id}),
                             ("recover", {}), ("inject_fault", {})):
            body = _query(raw, method, args)
            assert body["ok"] is False and body["error"] == "NotOwnerError", (method, body)
        with pytest.raises(NotOwnerError):
            other.activate()
        assert server.device.state is State.ACTIVE and server._owner == owner.client_id
        before = server.commands
        owner.send_velocity(VEL)
        assert until(lambda: server.commands > before)
        assert owner.state is State.ACTIVE
        # stop is open to every peer, owner or not, and does not end the owner's session
        other.stop()
        assert until(lambda: float(np.max(np.abs(server.device.commanded_velocity))) == 0.0)
        assert server.device.state is State.ACTIVE
        owner.deactivate()
        other.activate()  # free again: the next client may own it
        assert _query(raw, "status", {})["result"]["owner"] == other.client_id
    finally:
        raw.close()
        other.close()
        owner.close()


def test_an_owner_whose_session_the_daemon_ended_is_told(arm_server) -> None:
    """The refused owner raises instead of streaming into the void: here the daemon loses sight
    of the owner's client token (as on a lost link) and ends its session."""
    server, ep = arm_server
    owner = _proxy(ep)
    try:
        owner.activate()
        owner.send_velocity(VEL)
        assert until(lambda: server.commands >= 1)
        owner._client_token.undeclare()  # what the daemon sees when the client's link dies
        owner._client_token = None
        assert until(lambda: owner.state is State.INACTIVE)
        with pytest.raises(NotOwnerError, match="no longer accepts"):
            owner.send_velocity(VEL)
        assert server.device.state is State.INACTIVE
        owner.activate()  # on purpose, a new session
        owner.send_velocity(0 * VEL)
        assert owner.state is State.ACTIVE
    finally:
        owner.close()


def test_accepted_commands_are_recorded_with_who_sent_them(arm_server, tmp_path: Path) -> None:
    """Finding 7: the recorder joins the daemon, and peers do not forward each other's puts,
    so it never saw ``cmd``; the daemon now republishes what it accepted."""
    server, ep = arm_server
    out = tmp_path / "cmds.mcap"
    rec_session = open_session(session_dict(connect=[ep]))
    recorder = Recorder(out)
    streams = StreamRecorder(rec_session, RIG, recorder)
    owner = _proxy(ep)
    try:
        assert until(lambda: recorder.counts.get(keys.state_key(RIG, "right_arm"), 0) > 0)
        owner.activate()
        for _ in range(20):
            owner.send_velocity(VEL)
            time.sleep(0.005)
        owner.stop()
        topic = keys.accepted_key(RIG, "right_arm")
        assert until(lambda: recorder.counts.get(topic, 0) >= 21)
    finally:
        owner.close()
        streams.close()
        recorder.close()
        rec_session.close()
    cmds = [m.message for m in RecordingReader(out).messages({topic})]
    assert [c.kind for c in cmds] == ["velocity"] * 20 + ["stop"]
    assert all(isinstance(c, codec.AcceptedCommand) for c in cmds)
    assert {c.client for c in cmds} == {owner.client_id}
    assert len({c.session for c in cmds}) == 1 and cmds[0].session
    assert np.array_equal(cmds[0].values, VEL)


# -- skin: calibration beside the stream (finding 4) ----------------------------------------------
@pytest.fixture
def skin_server() -> Iterator[tuple[DeviceServer, str]]:
    ep = free_endpoint()
    skin = SimSkin(SimSkinConfig(), clock=MonotonicClock(), name="skin")
    with served(skin, RIG, session_dict(listen=[ep]), rate_hz=100.0) as server:
        yield server, ep


def test_calibration_never_stops_the_skin_stream_and_is_bounded(skin_server) -> None:
    server, ep = skin_server
    skin = _proxy(ep, "skin", "skin")
    reader = _proxy(ep, "skin", "skin")
    raw = open_session(session_dict(connect=[ep]))
    arrivals: list[float] = []
    reader.add_listener(lambda stamp, rx_ns: arrivals.append(time.monotonic()))
    try:
        assert until(lambda: reader.read().stamp.status is Status.OK)
        t0 = time.monotonic()
        skin.calibrate_baseline(1.0)
        t1 = time.monotonic()
        during = [t for t in arrivals if t0 < t < t1]
        # the sim skin makes a sample every 50 ms: about 20 arrive during the second-long call;
        # the old daemon held its lock meanwhile and published none (at most one in flight)
        assert len(during) >= 5, len(during)
        assert server.calibrations == 1
        assert reader.read().stamp.status is Status.OK
        with pytest.raises(ValueError, match="duration"):
            skin.calibrate_baseline(60.0)
        skin.activate()
        with pytest.raises(DeviceError, match="duration_s"):  # the daemon refuses it too
            skin.remote_call("calibrate_baseline", duration_s=60.0)
        skin.deactivate()
        # a peer that owns nothing cannot calibrate (nor freeze anything) at all
        for reply in raw.get(keys.rpc_key(RIG, "skin", "calibrate_baseline"),
                             payload=rpc.dumps({"duration_s": 3.0}), timeout=3.0):
            body = rpc.loads(reply.ok.payload.to_bytes())
            assert body["ok"] is False and body["error"] == "NotOwnerError"
        assert server.calibrations == 1
        assert skin.state is State.INACTIVE  # the transient session was given back
    finally:
        raw.close()
        reader.close()
        skin.close()


def test_calibration_runs_beside_other_rpcs(skin_server) -> None:
    """While a calibration runs, status (and every other RPC) still answers."""
    server, ep = skin_server
    skin = _proxy(ep, "skin", "skin")
    try:
        t = threading.Thread(target=skin.calibrate_baseline, args=(1.5,))
        t.start()
        assert until(lambda: skin.remote_call("status")["calibrating"])
        t.join(timeout=10.0)
        assert not t.is_alive()
        assert not skin.remote_call("status")["calibrating"]
    finally:
        skin.close()


def test_deactivate_reaches_a_daemon_whose_token_the_proxy_has_not_seen_yet(
        arm_server, monkeypatch: pytest.MonkeyPatch) -> None:
    """On a loaded host the daemon's liveliness token can arrive after open(), activate() and
    deactivate(); the daemon answered open's status call, so the deactivate must still reach
    it (it was skipped: the daemon kept the arm active and refused the next activate)."""
    server, ep = arm_server
    release = threading.Event()
    on_alive = RemoteDevice._on_alive

    def late(self: RemoteDevice, sample: object) -> None:
        release.wait(5.0)  # bounded: the token arrives at most 5 s late
        on_alive(self, sample)

    monkeypatch.setattr(RemoteDevice, "_on_alive", late)
    owner = _proxy(ep)
    try:
        owner.activate()
        owner.deactivate()
        assert server.device.state is State.INACTIVE
        owner.activate()  # a new session, not refused
        assert owner.state is State.ACTIVE and server.device.state is State.ACTIVE
    finally:
        release.set()
        owner.close()
