"""The TPC loop's own streams in a recording: a simulated execution recorded in-process (devices
and loop through its ``on_event`` hook) opens with every channel decodable, and the recorded
prediction, delta, corrections, holds, timing, commanded pose and scene agree with the run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.recording.test_foxglove import check_every_channel_decodes
from tests.view.helpers import taught_policy
from tpc_hw.control import workflow
from tpc_hw.control.rig_session import RigSession
from tpc_hw.errors import StaleDataError
from tpc_hw.recording.writer import LoopRecorder, Recorder, SessionRecorder, observers


@pytest.fixture(scope="module")
def policy():
    return taught_policy("right")


class _Stall:
    """A correction source that is stale on cycles [start, stop): the loop holds, then resumes."""

    touching = False

    def __init__(self, start: int, stop: int) -> None:
        self.n, self.start, self.stop = 0, start, stop

    def correction(self, t_ns, q, pose):
        self.n += 1
        if self.start <= self.n < self.stop:
            raise StaleDataError("stall (test)")
        return None


def test_an_execution_records_the_loop_streams_beside_the_devices(policy, tmp_path: Path):
    pol, ds = policy
    path = tmp_path / "exec.mcap"
    region = ([0.1, 0.2, 0.3], [0.02, 0.02, 0.03], None, "ball")
    with RigSession.open(None, only=("right_arm", "touchpads")) as s, \
            Recorder(path, models={"right_arm": "icub-v2.5"}) as rec:
        rig = s.rig.meta.name
        SessionRecorder(rec, rig).attach(s)
        loop_rec = LoopRecorder(rec, rig, regions={"right_arm": region})
        stall = _Stall(30, 36)

        def add_stall(loop):
            loop.sources = [*loop.sources, stall]

        swipes = [workflow.SwipeSpec(0, 0.0, -300.0, 0.5, 0.4)]
        res = workflow.execute(s, pol, ds, swipes=swipes,
                               on_loop=observers(loop_rec.attach, add_stall))
    assert res.completed and res.corrected.any()
    msgs = check_every_channel_decodes(path)
    base = f"tpc/{rig}/loop/right_arm"
    for event in ("prediction", "delta", "correction", "target", "path", "scene"):
        assert msgs[f"{base}/{event}"], event
    # device streams beside: the arm the loop read (with its Foxglove twins) and its commands
    assert msgs[f"tpc/{rig}/right_arm/state"] and msgs[f"tpc/{rig}/right_arm/state/hand"]
    assert msgs[f"tpc/{rig}/right_arm/cmd"] and msgs[f"tpc/{rig}/touchpads/state"]
    # the recorded delta is the run's, and the corrections add up to it
    last = msgs[f"{base}/delta"][-1]
    np.testing.assert_allclose(last["delta"], res.deltas[-1], atol=1e-12)
    eps = np.array([m["delta_eps"] for m in msgs[f"{base}/correction"]])
    np.testing.assert_allclose(eps.sum(axis=0)[:3], res.deltas[-1][:3], atol=1e-9)
    assert {m["source"] for m in msgs[f"{base}/correction"]} == {"touchpads"}
    # one prediction per executed cycle, tau on the loop's grid
    taus = [m["tau"] for m in msgs[f"{base}/prediction"]]
    assert taus[: len(res.taus)] == pytest.approx(res.taus.tolist())
    # the hold of the stale source, then its release, loop-wide
    holds = msgs[f"tpc/{rig}/loop/hold"]
    assert [(h["released"], "stall (test)" in h["reason"]) for h in holds] == [
        (False, True), (True, True)]
    assert len(res.holds) == 1
    timing = msgs[f"tpc/{rig}/loop/timing"]
    assert timing and all(t["rate_hz"] > 0 and t["missed_deadlines"] >= 0 for t in timing)
    # the scene: envelope (one ellipsoid per path point), the region box, correction arrows
    scene = [e for m in msgs[f"{base}/scene"] for e in m["entities"]]
    by_id = {e["id"]: e for e in scene}
    path_msg = msgs[f"{base}/path"][0]
    assert len(by_id["envelope"]["spheres"]) == len(path_msg["poses"]) > 2
    box = by_id["grasp_region"]["cubes"][0]
    assert box["size"] == pytest.approx({"x": 0.04, "y": 0.04, "z": 0.06})
    assert box["pose"]["position"] == pytest.approx({"x": 0.1, "y": 0.2, "z": 0.3})
    arrows = [e for e in scene if e["id"] == "corrections"][-1]["arrows"]
    assert len(arrows) == int((np.abs(eps[:, :3]).sum(axis=1) > 0).sum())


@pytest.mark.integration
def test_tpc_hw_up_with_a_policy_records_the_loop_beside_the_daemons(policy, tmp_path: Path):
    pol, ds = policy
    pol.save(tmp_path / "p.npz")
    out = tmp_path / "up.mcap"
    res = subprocess.run([sys.executable, "-m", "tpc_hw", "up", "--policy",
                          str(tmp_path / "p.npz"), "--record", str(out)],
                         capture_output=True, text=True, timeout=180,
                         cwd=Path(__file__).resolve().parents[2])
    assert res.returncode == 0, res.stdout + res.stderr
    msgs = check_every_channel_decodes(out)
    loop = [t for t in msgs if "/loop/" in t]
    for event in ("prediction", "delta", "target", "path", "scene"):
        assert any(t.endswith(f"/{event}") and msgs[t] for t in loop), (event, loop)
    assert any(t.endswith("/loop/timing") and msgs[t] for t in loop), loop
    assert any(t.endswith("/state/hand") for t in msgs)  # the daemons' arm beside it


def test_the_arm_is_drawn_with_its_devices_robot_model(tmp_path: Path):
    """The rig's ``model`` of an arm picks the URDF the transforms come from and is attached."""
    from mcap.reader import make_reader

    from tpc_hw.robot.kinematics import ArmModel
    from tpc_hw.samples import JointState, Stamp

    q = np.array([-0.3, 0.4, 0.1, 0.9, -0.2, 0.1, 0.05])
    other = ArmModel("right", robot="iCubNancy01")
    default = ArmModel("right")
    assert not np.allclose(other.fk(q)[:3], default.fk(q)[:3], atol=1e-4)
    path = tmp_path / "m.mcap"
    with Recorder(path, models={"arm": "iCubNancy01"}) as rec:
        rec.write_sample("tpc/r/arm/state", JointState(Stamp(1, 1), q, np.zeros(7),
                                                       other.joint_names))
    msgs = check_every_channel_decodes(path)
    p = msgs["tpc/r/arm/state/hand"][0]["pose"]["position"]
    np.testing.assert_allclose([p[k] for k in "xyz"], other.fk(q)[:3], atol=1e-9)
    with open(path, "rb") as f:
        assert [a.name for a in make_reader(f).iter_attachments()] == ["iCubNancy01.urdf"]


def test_tpc_hw_execute_records_devices_and_loop_to_mcap_and_view_opens_it(
        policy, tmp_path: Path, capsys):
    from tpc_hw.cli import main

    pol, ds = policy
    pol.save(tmp_path / "p.npz")
    ds.save(tmp_path / "d.npz")
    out = tmp_path / "run.mcap"
    assert main(["execute", "--policy", str(tmp_path / "p.npz"), "--dataset",
                 str(tmp_path / "d.npz"), "--swipe", "0:0:-300:0.5:0.4", "--record",
                 str(out)]) == 0
    assert "devices and loop streams" in capsys.readouterr().out
    msgs = check_every_channel_decodes(out)
    rig = next(t.split("/")[1] for t in msgs)
    assert msgs[f"tpc/{rig}/loop/right_arm/correction"]
    assert msgs[f"tpc/{rig}/right_arm/state/tf"] and msgs[f"tpc/{rig}/touchpads/state"]
    assert main(["view", "--recording", str(out), "--max-s", "0"]) == 0
    shown = capsys.readouterr().out
    assert "view: showing run.mcap" in shown and "loop messages" in shown
