"""The lab view of a recording (a time slider replays it into the scene) and of a two-arm
loop, driven on the server side (the page is the same one the browser test loads)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.recording.test_foxglove import check_every_channel_decodes
from tests.view.helpers import taught_policy
from tpc_hw.control import workflow
from tpc_hw.control.loop import ArmTask, MultiArmLoop
from tpc_hw.control.rig_session import RigSession
from tpc_hw.recording.writer import LoopRecorder, Recorder, SessionRecorder
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.models import arm_model_for
from tpc_hw.view.app import LabView
from tpc_hw.view.probe import LiveState, observe_session
from tpc_hw.view.timeline import Timeline


@pytest.fixture(scope="module")
def policy():
    return taught_policy("right")


@pytest.fixture(scope="module")
def recording(policy, tmp_path_factory):
    """An execution with touch corrections recorded in-process (devices and loop), with the
    grasp region of its task."""
    pol, ds = policy
    path = tmp_path_factory.mktemp("rec") / "exec.mcap"
    region = ([-0.25, 0.15, 0.0], [0.02, 0.03, 0.02], None, "ball")
    with RigSession.open(None, only=("right_arm", "touchpads")) as s, Recorder(path) as rec:
        SessionRecorder(rec, "lab", s.clock).attach(s)
        loop_rec = LoopRecorder(rec, "lab", regions={"right_arm": region}, log_clock=s.clock)
        swipes = [workflow.SwipeSpec(0, 0.0, -300.0, 0.5, 0.4)]
        res = workflow.execute(s, pol, ds, swipes=swipes, on_loop=loop_rec.attach)
    assert res.completed and res.corrected.any()
    return path, res, region


def test_the_time_slider_replays_the_recording_into_the_scene(recording, policy):
    path, res, region = recording
    msgs = check_every_channel_decodes(path)
    deltas = msgs["tpc/lab/loop/right_arm/delta"]
    arm_json = msgs["tpc/lab/right_arm/state/json"]
    tl = Timeline(path)
    assert tl.arms == ["right_arm"] and tl.duration_s > 1.0
    view = LabView(robot=False)
    try:
        view.add_timeline(tl)
        assert view.slider.max == pytest.approx(tl.duration_s)
        # the end of the run: the final delta, every correction, the region
        view.slider.value = tl.duration_s  # what a drag in the page sends
        w = view.state.current()
        assert w.loop is None and set(w.arms) == {"right_arm"}
        np.testing.assert_allclose(w.delta, res.deltas[-1], atol=1e-12)
        n_corr = len(w.corrections)
        assert n_corr > 0
        assert view.regions["right_arm"][3] == "ball"
        np.testing.assert_allclose(view.regions["right_arm"][1], region[1], atol=1e-12)
        # the envelope comes back from the recorded SceneUpdate: the policy's covariances
        tr = w.arms["right_arm"]
        _, sig = pol_cov = policy[0].predict_batch(tr.taus)
        assert pol_cov is not None
        np.testing.assert_allclose(tr.cov_path, np.asarray(sig)[:, :3, :3], atol=1e-9)
        # back to the start: no correction yet, the first recorded arm sample
        view.seek(0.0)
        w0 = view.state.current()
        assert w0 is not w and len(w0.corrections) == 0
        q0 = np.array(arm_json[0]["position"])
        np.testing.assert_allclose(view.state.joints["right_arm"], q0, atol=1e-12)
        # half-way: the newest delta and arm sample recorded by then
        t_half = tl.duration_s / 2
        view.seek(t_half)
        t_ns = tl.t0_ns + round(t_half * 1e9)
        seen = [m for (t, ev, arm, m) in tl.events if ev == "delta" and t <= t_ns]
        np.testing.assert_allclose(view.state.current().delta, seen[-1]["delta"], atol=1e-12)
        assert 0 < len(seen) < len(deltas)
        st = tl.streams["right_arm"]
        i = max(k for k, t in enumerate(st.times) if t <= t_ns)
        np.testing.assert_allclose(view.state.joints["right_arm"], st.samples[i].q)
        # forward again: the same end state as before
        view.seek(tl.duration_s)
        assert len(view.state.current().corrections) == n_corr
        view._draw()  # the scene draws the recorded loop without a live one behind it
        assert "right_arm" in view._arm_handles and "right_arm" in view._regions_drawn
    finally:
        view.close()


def test_the_view_draws_both_arms_of_a_two_arm_loop(policy):
    right, _ = policy
    left, _ = taught_policy("left")

    class Nudge:
        """Correct the left arm 1 mm along +z on 20 cycles (a scripted teacher)."""

        touching = False

        def __init__(self) -> None:
            self.n = 0

        def correction(self, t_ns, q, pose):
            self.n += 1
            return np.r_[0.0, 0.0, 1e-3, np.zeros(4)] if 10 <= self.n < 30 else None

    state = LiveState()
    with RigSession.open(None, only=("right_arm", "left_arm")) as s:
        observe_session(s, state)
        tasks = []
        for side, pol in (("right", right), ("left", left)):
            arm = s.arm(side)
            model = arm_model_for(arm)
            tasks.append(ArmTask(arm, pol, model, IkController(model),
                                 [Nudge()] if side == "left" else []))
        loop = MultiArmLoop(tasks, clock=s.clock, config=s.control.loop)
        w = state.watch_loop(loop)
        res = loop.run()
    assert res.completed
    assert set(w.arms) == {"right_arm", "left_arm"}
    assert w.arms["left_arm"].side == "left" and w.arms["right_arm"].side == "right"
    np.testing.assert_allclose(w.arms["left_arm"].delta, res["left_arm"].deltas[-1],
                               atol=1e-12)
    assert len(w.arms["left_arm"].corrections) == 20 and not w.arms["right_arm"].corrections
    for tr in w.arms.values():
        assert tr.mean_path is not None and tr.commanded is not None
    view = LabView(state, robot=False)
    try:
        view._draw()
        assert set(view._arm_handles) == {"right_arm", "left_arm"}
        assert "left_arm" in view.md_loop.content and "right_arm" in view.md_loop.content
        assert {"right_arm", "left_arm"} <= set(view._hands)
    finally:
        view.close()


def test_a_recorded_view_needs_something_to_show(tmp_path: Path):
    path = tmp_path / "empty.mcap"
    Recorder(path).close()
    with pytest.raises(ValueError, match="nothing|no device samples"):
        Timeline(path)


def test_a_lab_task_shows_its_grasp_region_in_the_view_and_the_recording(tmp_path: Path):
    from tpc_hw.recording.writer import observers
    from tpc_hw.sim_backends.lab.world import TASKS
    from tpc_hw.view.attach import _watching

    pol, ds = taught_policy("right", task="ball")
    path = tmp_path / "ball.mcap"
    view = LabView(robot=False)
    try:
        with RigSession.open(None, only=("right_arm", "touchpads")) as s, \
                Recorder(path) as rec:
            view.attach(s)
            rec_hook = LoopRecorder(rec, "lab", dataset=ds, log_clock=s.clock).attach
            res = workflow.execute(s, pol, ds, on_loop=observers(_watching(view, ds), rec_hook))
        assert res.completed
        task = TASKS["ball"]
        goal, tol, axes, label = view.regions["right_arm"]
        assert label == "ball" and tuple(tol) == task.region.tol_xyz
        np.testing.assert_allclose(goal, task.goal[:3], atol=1e-12)
        view._draw()
        assert view._regions_drawn["right_arm"] is view.regions["right_arm"]
    finally:
        view.close()
    scene = check_every_channel_decodes(path)["tpc/lab/loop/right_arm/scene"]
    box = next(e for m in scene for e in m["entities"] if e["id"] == "grasp_region")
    assert box["texts"][0]["text"] == "ball"
    p = box["cubes"][0]["pose"]["position"]
    np.testing.assert_allclose([p[k] for k in "xyz"], task.goal[:3], atol=1e-12)
    s = box["cubes"][0]["size"]
    np.testing.assert_allclose([s[k] for k in "xyz"], 2 * np.array(task.region.tol_xyz))
    # a task the lab does not know has no region
    from tpc_hw.view.regions import dataset_task, lab_region

    _, unknown = taught_policy("right")
    assert dataset_task(unknown) is None and lab_region("no such task") is None
    assert Timeline(path).regions["right_arm"][3] == "ball"


def test_a_recording_of_devices_only_shows_them_without_a_loop(tmp_path: Path):
    from tests.recording.helpers import record_sim

    path = tmp_path / "arm.mcap"
    written = record_sim(path, "arm", seconds=0.5)
    tl = Timeline(path)
    state = LiveState()
    tl.apply(state, tl.duration_s)
    assert state.current() is None
    np.testing.assert_allclose(state.joints["arm"], written[-1].q)
