"""``tpc-hw demo --view``: every loop the simulated lab runs is shown in the view, with the grasp
region of the task it executes."""

from __future__ import annotations

import numpy as np

from tests.view.helpers import taught_policy
from tpc_hw.sim_backends.lab.session import Lab
from tpc_hw.sim_backends.lab.world import TASKS
from tpc_hw.view.app import LabView
from tpc_hw.view.attach import lab_watcher


def test_the_labs_executions_are_watched_with_their_grasp_region():
    policy, _ = taught_policy("right", task="ball")
    view = LabView(robot=False)
    lab = Lab.open()
    try:
        lab_watcher(view)(lab)  # what demo --view does with each unit's lab
        assert lab.on_loop is not None
        res = lab.execute(policy, TASKS["ball"])
        assert res.completed
        assert len(view.state.loops) == 1
        watch = view.state.loops[0]
        assert set(watch.arms) == {"right_arm"}
        assert watch.arms["right_arm"].commanded is not None  # the loop's stream reached it
        goal, tol, _, label = view.regions["right_arm"]
        assert label == "ball" and tuple(tol) == TASKS["ball"].region.tol_xyz
        np.testing.assert_allclose(goal, TASKS["ball"].goal[:3], atol=1e-12)
        assert "right_arm" in view.state.joints  # the lab's devices are observed too
    finally:
        lab.close()
        view.close()


def test_demo_view_hands_the_labs_observer_to_the_demo(monkeypatch):
    from tpc_hw.cli import main
    from tpc_hw.sim_backends.lab import demo

    seen: dict = {}

    def fake_run(out, **kw):
        seen.update(kw)
        return {}

    monkeypatch.setattr(demo, "run", fake_run)
    monkeypatch.setattr("tpc_hw.view.attach.has_display", lambda: False)
    assert main(["demo", "--quick", "--view", "--out", "unused"]) == 0
    assert callable(seen["on_lab"])
