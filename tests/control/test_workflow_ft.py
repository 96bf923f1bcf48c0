"""An FT sensor mounted on the arm guards ``workflow.execute`` (limits: ``[control.ft]``)."""

from __future__ import annotations

import tomllib

import numpy as np

from tests.sim_rig import SIM_RIGHT_ARM
from tests.view.helpers import taught_policy
from tpc_hw.config import parse_rig
from tpc_hw.control import workflow
from tpc_hw.control.rig_session import RigSession

RIG = SIM_RIGHT_ARM + """
[devices.ft]
backend = "sim.ft"
side = "right"
MOUNT
"""


def _run(mount: str, control: str = "") -> tuple[object, object, object]:
    policy = taught_policy("right")[0]
    rig = parse_rig(tomllib.loads(RIG.replace("MOUNT", mount) + control), source="ft_rig.toml")
    loops: list = []
    with RigSession.open(rig) as s:
        arm, ft = s.devices["right_arm"], s.devices["ft"]
        # in one process the simulated sensor feels the simulated arm it sits on
        assert np.array_equal(ft._q_source(), arm.true_q)
        res = workflow.execute(s, policy, on_loop=loops.append)
    return res, loops[0].lanes[0], ft


def test_a_mounted_sensor_guards_the_run_and_a_normal_run_is_not_held():
    res, lane, ft = _run('mounted_on = "right_arm"')
    assert lane.ft is ft and lane.ft_guard is not None
    assert res.aborted is None and not res.holds


def test_the_guard_uses_the_rigs_limits():
    res, lane, _ = _run('mounted_on = "right_arm"',
                        "[control.ft]\nforce_n = 0.1\ntorque_nm = 0.01\n")
    assert lane.ft_guard.config.force_n == 0.1
    # the sensor's noise and drift alone exceed such limits: the arm holds, with its reason
    assert res.holds and "ft" in res.holds[0].reason.lower()


def test_a_sensor_mounted_on_no_arm_does_not_guard():
    _, lane, _ = _run("")
    assert lane.ft is None
