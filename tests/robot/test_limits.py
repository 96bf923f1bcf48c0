"""The iCub arm limits: real numbers, inside the URDF, matching the icub-models control board."""

from __future__ import annotations

import re
from pathlib import Path

import icub_models
import numpy as np
import pinocchio as pin
import pytest

from tpc_hw.robot.kinematics import DEFAULT_ROBOT
from tpc_hw.robot.limits import (
    arm_joint_names,
    coupled_margins,
    icub_arm_limits,
    within_coupled_limits,
)


def _installed_ini(side: str) -> Path:
    urdf = Path(icub_models.get_model_file(DEFAULT_ROBOT))
    # <share>/iCub/robots/<robot>/model.urdf -> <share>/iCub/conf/
    path = urdf.parents[2] / "conf" / f"gazebo_icub_{side}_arm_no_hand_for_no_hand_model.ini"
    assert path.is_file(), f"icub-models control-board file not found at {path}"
    return path


def _ini_vector(text: str, key: str) -> np.ndarray:
    m = re.search(rf"^{key}\s+(.+)$", text, flags=re.MULTILINE)
    assert m, f"{key} missing"
    return np.array([float(v) for v in m.group(1).split()])


@pytest.mark.parametrize("side", ["right", "left"])
def test_limits_are_the_icub_models_control_board_limits(side: str) -> None:
    lim = icub_arm_limits(side)
    text = _installed_ini(side).read_text()
    np.testing.assert_allclose(np.rad2deg(lim.q_min), _ini_vector(text, "jntPosMin"))
    np.testing.assert_allclose(np.rad2deg(lim.q_max), _ini_vector(text, "jntPosMax"))
    np.testing.assert_allclose(np.rad2deg(lim.dq_max), _ini_vector(text, "jntVelMax"))


@pytest.mark.parametrize("side", ["right", "left"])
def test_position_limits_lie_inside_the_urdf_and_velocity_is_not_the_placeholder(side: str) -> None:
    lim = icub_arm_limits(side)
    model = pin.buildModelFromUrdf(str(icub_models.get_model_file(DEFAULT_ROBOT)))
    for i, name in enumerate(lim.names):
        jid = model.getJointId(name)
        assert jid < model.njoints, name
        iq = model.idx_qs[jid]
        assert model.lowerPositionLimit[iq] - 1e-9 <= lim.q_min[i] < lim.q_max[i]
        assert lim.q_max[i] <= model.upperPositionLimit[iq] + 1e-9
        assert model.velocityLimit[model.idx_vs[jid]] > 1000  # the URDF's is a placeholder
    assert np.all((lim.dq_max > 0.5) & (lim.dq_max < 4.0))  # rad/s: 100 deg/s
    assert np.all(lim.ddq_max > 0) and np.all(lim.dddq_max > lim.ddq_max)


def test_every_quantity_names_its_source() -> None:
    lim = icub_arm_limits("right")
    assert len(lim.sources) == 4
    q, dq, ddq, dddq = lim.sources
    assert q.startswith("q:") and "gazebo_icub_right_arm" in q
    assert dq.startswith("dq:") and "jntVelMax" in dq
    assert "engineering" in ddq and "engineering" in dddq


def test_names_follow_the_control_board_order() -> None:
    assert arm_joint_names("right") == (
        "r_shoulder_pitch",
        "r_shoulder_roll",
        "r_shoulder_yaw",
        "r_elbow",
        "r_wrist_prosup",
        "r_wrist_pitch",
        "r_wrist_yaw",
    )
    assert arm_joint_names("left")[3] == "l_elbow"
    with pytest.raises(ValueError, match="side"):
        icub_arm_limits("middle")  # type: ignore[arg-type]


def test_coupled_limits_accept_the_rest_posture_and_refuse_the_known_bad_ones() -> None:
    rest = np.deg2rad([-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0])
    assert within_coupled_limits(rest)
    assert np.all(coupled_margins(rest) > 0)
    low_roll = rest.copy()
    low_roll[1] = np.deg2rad(10.0)  # upper arm against the torso (line at 23..28 deg)
    assert not within_coupled_limits(low_roll)
    high_abd = rest.copy()
    high_abd[1] = np.deg2rad(120.0)  # beyond the 100 deg abduction of the cables
    assert not within_coupled_limits(high_abd)
    folded = rest.copy()
    folded[3], folded[4] = np.deg2rad(106.0), np.deg2rad(60.0)  # forearm into the upper arm
    assert not within_coupled_limits(folded)
    folded[4] = 0.0
    assert within_coupled_limits(folded)
