"""``workflow.execute_bimanual``: both arms of a rig run their policies in one loop."""

from __future__ import annotations

import tomllib

import numpy as np

from tests.sim_rig import TWO_ARMS_TWO_PADS
from tests.view.helpers import taught_policy
from tpc_hw.config import parse_rig
from tpc_hw.control import workflow
from tpc_hw.control.loop import MultiArmLoop
from tpc_hw.control.rig_session import RigSession

RIG = TWO_ARMS_TWO_PADS


def test_both_arms_run_at_once_and_a_left_swipe_corrects_only_the_left_arm():
    policies = {"right": taught_policy("right")[0], "left": taught_policy("left")[0]}
    seen: list[object] = []
    rig = parse_rig(tomllib.loads(RIG), source="two_arms.toml")
    with RigSession.open(rig) as s:
        res = workflow.execute_bimanual(
            s, policies, swipes={"left": [workflow.SwipeSpec(0, 0.0, -300.0, 0.3, 0.4)]},
            on_loop=seen.append,
        )
    assert len(seen) == 1 and isinstance(seen[0], MultiArmLoop)
    assert res.completed, res.aborted
    right, left = res["right_arm"], res["left_arm"]
    assert right.taus.shape == left.taus.shape  # one schedule
    for r in (right, left):  # each hand moved along its own policy
        assert np.linalg.norm(r.poses[-1, :3] - r.poses[0, :3]) > 0.01
    assert np.abs(left.deltas[-1]).max() > 0.0
    assert np.abs(right.deltas).max() == 0.0
