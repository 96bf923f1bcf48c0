"""``tpc-hw up`` and ``tpc-hw record`` as a user runs them (real processes, loopback only)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.procs import reaped
from tests.transport.daemons import Daemon, write_rig
from tpc_hw.clock import SimClock
from tpc_hw.recording.reader import RecordingReader
from tpc_hw.recording.replay import ReplayConfig, ReplayDevice
from tpc_hw.samples import Status
from tpc_hw.transport.zenoh_config import free_port

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]


def _tpc(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tpc_hw", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO)


def _rig(tmp_path: Path, name: str) -> Path:
    return write_rig(tmp_path, name, {
        "right_arm": {"backend": "sim.arm", "side": "right", "rate_hz": 100.0},
        "imu": {"backend": "sim.imu"},
    })


@pytest.mark.parametrize("mode", ["in-process", "processes"])
def test_up_serves_every_device_and_records_their_streams(tmp_path: Path, mode: str) -> None:
    rig = _rig(tmp_path, "uprig")
    out = tmp_path / "up.mcap"
    extra = ["--processes"] if mode == "processes" else []
    res = _tpc("up", "--rig", str(rig), "--max-s", "1.5", "--record", str(out), "--print-rig",
               *extra)
    assert res.returncode == 0, res.stderr
    assert "2 daemon(s)" in res.stdout and 'backend = "remote"' in res.stdout
    topics = RecordingReader(out).topics()
    assert set(topics) == {"tpc/uprig/right_arm/state", "tpc/uprig/imu/state"}
    assert min(topics.values()) > 10


def test_record_then_replay_a_live_daemon(tmp_path: Path) -> None:
    rig = _rig(tmp_path, "recrig")
    out = tmp_path / "live.mcap"
    with Daemon(rig, ["imu"]) as d:
        d.wait_ready()
        res = _tpc("record", "--rig", str(rig), "--connect", d.endpoint, "--out", str(out),
                   "--max-s", "1.0")
    assert res.returncode == 0, res.stderr
    assert "tpc/recrig/imu/state" in res.stdout
    recorded = [m.message for m in RecordingReader(out).messages()]
    assert len(recorded) > 10
    assert all(b.stamp.seq > a.stamp.seq for a, b in zip(recorded, recorded[1:], strict=False))
    by_seq = {m.stamp.seq: m for m in recorded}
    clock = SimClock()
    with ReplayDevice(ReplayConfig(protocol="imu", path=str(out), device="imu"),
                      clock=clock) as dev:
        seen = []
        for _ in range(400):  # 2 s of playback in 5 ms steps: past the end of the recording
            s = dev.read()
            assert s.stamp.status is Status.OK
            if not seen or seen[-1] != s.stamp.seq:
                seen.append(s.stamp.seq)
                assert np.array_equal(s.quat, by_seq[s.stamp.seq].quat)
            clock.advance_s(0.005)
        assert seen == sorted(seen) and set(seen) <= set(by_seq)
        assert seen[0] == recorded[0].stamp.seq and seen[-1] == recorded[-1].stamp.seq
        assert len(seen) >= len(recorded) // 2  # read every 5 ms, recorded every 10 ms


def test_serve_refuses_unknown_devices_and_proxies(tmp_path: Path) -> None:
    rig = write_rig(tmp_path, "bad", {
        "imu": {"backend": "sim.imu"},
        "far": {"backend": "remote", "protocol": "imu", "device": "far"},
    })
    ep = f"tcp/127.0.0.1:{free_port()}"
    res = _tpc("serve", "nosuch", "--rig", str(rig), "--listen", ep)
    assert res.returncode == 2 and "no device 'nosuch'" in res.stderr
    res = _tpc("serve", "far", "--rig", str(rig), "--listen", ep)
    assert res.returncode == 2 and "proxy" in res.stderr
    res = _tpc("serve", "imu", "--rig", str(rig))
    assert res.returncode == 2 and "no endpoint" in res.stderr


def test_up_runs_the_tpc_loop_over_remote_proxies(tmp_path: Path) -> None:
    from tpc_hw.cli import main

    rig = tmp_path / "loop.toml"
    rig.write_text('[rig]\nname = "looprig"\nclock = "sim"\n\n'
                   '[devices.right_arm]\nbackend = "sim.arm"\nside = "right"\nrate_hz = 200.0\n\n'
                   '[devices.touchpads]\nbackend = "sim.touchpads"\n\n'
                   '[devices.imu]\nbackend = "sim.imu"\n\n'
                   '[control.loop]\nrate_hz = 50.0\n')
    demos, policy = tmp_path / "demos.npz", tmp_path / "policy.npz"
    assert main(["teach", "--rig", str(rig), "--out", str(demos), "--demos", "2",
                 "--duration", "1.0", "--rest", "0.2", "--n-points", "30"]) == 0
    assert main(["derive", str(demos), "--out", str(policy), "--k-max", "2"]) == 0
    res = _tpc("up", "--rig", str(rig), "--processes", "--policy", str(policy),
               timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "execution over zenoh" in res.stdout and "completed" in res.stdout


def test_record_holds_the_commands_the_arm_daemon_accepted(tmp_path: Path) -> None:
    """Issue 12 finding 7: ``record`` held 0 command messages (peers do not forward each
    other's puts); the daemon's ``cmd_accepted`` stream reaches it, with the sender."""
    from tpc_hw.transport.remote import RemoteConfig, RemoteDevice

    rig = _rig(tmp_path, "cmdrig")
    out = tmp_path / "cmds.mcap"
    with Daemon(rig, ["right_arm"]) as d:
        d.wait_ready()
        record = subprocess.Popen([sys.executable, "-m", "tpc_hw", "record", "--rig", str(rig),
                                   "--connect", d.endpoint, "--out", str(out), "--max-s", "20"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  cwd=REPO)
        with reaped(record) as rec:
            assert rec.stdout is not None and rec.stdout.readline().startswith("recording")
            arm = RemoteDevice(RemoteConfig(protocol="arm", device="right_arm", rig="cmdrig",
                                            connect=(d.endpoint,), open_timeout_s=10.0)).open()
            try:
                arm.activate()
                v = np.zeros(7)
                for _ in range(30):
                    arm.send_velocity(v)
                    time.sleep(0.01)
                time.sleep(0.5)  # let the last accepted commands reach the recorder
                client = arm.client_id
            finally:
                arm.close()
            rec.send_signal(signal.SIGINT)
            rec.wait(timeout=20)
    assert rec.returncode == 0
    topic = "tpc/cmdrig/right_arm/cmd_accepted"
    cmds = [m.message for m in RecordingReader(out).messages({topic})]
    assert [c.kind for c in cmds].count("velocity") == 30
    assert {c.client for c in cmds if c.kind == "velocity"} == {client}
