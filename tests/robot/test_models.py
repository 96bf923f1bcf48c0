"""The robot model is the rig's choice: a second icub-models robot is a rig change, not code."""

from __future__ import annotations

from pathlib import Path

import icub_models
import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.config import build_device, load_rig
from tpc_hw.errors import ConfigError
from tpc_hw.robot.limits import icub_arm_limits
from tpc_hw.robot.models import DEFAULT_MODEL, arm_model_for, robot_model

# iCubGenova03 has the iCub arm joints and frames with a different upper arm / forearm geometry
# than iCubGazeboV2_5 (its hand lands elsewhere at the same joint angles)
OTHER = "iCubGenova03"
Q = np.radians([-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0])


def _rig(tmp_path: Path, arm_table: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(f'[rig]\nname = "t"\n\n[devices.right_arm]\n{arm_table}\n')
    return p


def _open_arm(path: Path | None):
    rig = load_rig(path)
    arm = build_device(rig.devices["right_arm"], SimClock())
    arm.open()
    return arm


def test_the_installed_icub_models_ships_the_second_model() -> None:
    assert OTHER in icub_models.get_robot_names()


def test_a_rig_naming_another_model_gives_other_kinematics_through_the_same_path(
    tmp_path: Path,
) -> None:
    default_arm = _open_arm(None)
    other_arm = _open_arm(_rig(tmp_path, f'backend = "sim.arm"\nside = "right"\nmodel = "{OTHER}"'))
    try:
        assert default_arm.model_name == DEFAULT_MODEL and other_arm.model_name == OTHER
        a, b = arm_model_for(default_arm), arm_model_for(other_arm)
        assert a.robot == "iCubGazeboV2_5" and b.robot == OTHER
        assert a.joint_names == b.joint_names == other_arm.joint_names
        # same joint angles, different robot: the hand is elsewhere (by more than a centimetre)
        assert np.linalg.norm(a.fk(Q)[:3] - b.fk(Q)[:3]) > 0.01
        # the simulated arm's own kinematics (its sensors' frames) follow the rig too
        assert np.array_equal(other_arm.kinematics.fk(Q), b.fk(Q))
    finally:
        default_arm.close()
        other_arm.close()


def test_the_default_rig_names_icub_v2_5_and_its_limits_with_sources() -> None:
    rig = load_rig(None)
    for name, side in (("right_arm", "right"), ("left_arm", "left")):
        cfg = rig.devices[name].config
        assert cfg.model == "icub-v2.5"
        lim = robot_model(cfg.model).default_limits(side)
        ref = icub_arm_limits(side)
        assert lim.names == ref.names and np.array_equal(lim.q_max, ref.q_max)
        assert len(lim.sources) == 4 and all(s for s in lim.sources)


def test_a_model_named_by_its_icub_models_name_says_where_its_limits_come_from() -> None:
    m = robot_model(OTHER)
    assert m.urdf_path() == str(icub_models.get_model_file(OTHER))
    lim = m.default_limits("left")
    assert lim.names[0] == "l_shoulder_pitch"
    assert all(OTHER in s for s in lim.sources)  # not passed off as the robot's own numbers
    assert robot_model("iCubGazeboV2_5") is robot_model("icub-v2.5")


def test_joint_count_comes_from_the_model() -> None:
    arm = _open_arm(None)
    try:
        m = robot_model(arm.model_name)
        assert arm_model_for(arm).nq == m.n_joints == len(arm.limits.q_min) == len(arm.read().q)
    finally:
        arm.close()


@pytest.mark.parametrize("backend", ["sim.arm", "icub.yarp"])
def test_an_unknown_model_is_a_config_error_naming_file_key_and_choices(
    tmp_path: Path, backend: str
) -> None:
    path = _rig(tmp_path, f'backend = "{backend}"\nside = "right"\nmodel = "iCubMars01"')
    with pytest.raises(ConfigError) as info:
        load_rig(path)
    msg = str(info.value)
    assert str(path) in msg and "devices.right_arm" in msg
    assert "iCubMars01" in msg and "icub-v2.5" in msg and OTHER in msg
