"""Matrix M of the touchpads and the skin class increments behave as the papers describe."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.clock import SimClock
from tpc_hw.control.mapping import (
    SKIN_CLASSES,
    TouchpadCorrection,
    TouchpadMappingConfig,
    rotate_twist,
    skin_class_increment,
    wrist_twist,
)
from tpc_hw.control.poses import pose_add
from tpc_hw.errors import StaleDataError

from .fakes import FakeTouchpads, LinearModel

KV, KW = 1e-4, 1e-3


def pads(**kw: float) -> tuple[np.ndarray, np.ndarray]:
    du, dv = np.zeros(5), np.zeros(5)
    for key, val in kw.items():
        (du if key[0] == "u" else dv)[int(key[1])] = val
    return du, dv


def test_slides_along_the_arm_that_agree_translate_along_it():
    tw = wrist_twist(*pads(u0=10, u2=10), KV, KW)
    assert tw[2] == pytest.approx(-2 * KV * 10)
    assert np.allclose(tw[[0, 1, 3, 4, 5]], 0)


def test_slides_along_the_arm_that_disagree_rotate():
    tw = wrist_twist(*pads(u0=10, u2=-10), KV, KW)
    assert np.allclose(tw[:3], 0)
    assert tw[3] == pytest.approx(-2 * KW * 10)
    tw13 = wrist_twist(*pads(u1=-5, u3=5), KV, KW)
    assert np.allclose(tw13[:3], 0)
    assert tw13[4] == pytest.approx(-2 * KW * 5)


def test_slides_across_the_arm_translate_when_physically_agreeing_and_roll_otherwise():
    # opposite pads see one physical direction with opposite v signs (module docstring)
    across = wrist_twist(*pads(v0=-8, v2=8), KV, KW)
    assert across[0] == pytest.approx(2 * KV * 8)
    assert np.allclose(across[1:], 0)
    across13 = wrist_twist(*pads(v1=8, v3=-8), KV, KW)
    assert across13[1] == pytest.approx(2 * KV * 8)
    assert np.allclose(np.delete(across13, 1), 0)
    roll = wrist_twist(*pads(v0=3, v1=3, v2=3, v3=3), KV, KW)
    assert np.allclose(roll[:5], 0)
    assert roll[5] == pytest.approx(4 * KW * 3)


def test_matrix_is_linear_and_signs_flip_with_the_slide():
    rng = np.random.default_rng(1)
    du, dv = rng.normal(size=5), rng.normal(size=5)
    a = wrist_twist(du, dv, KV, KW)
    assert np.allclose(wrist_twist(-du, -dv, KV, KW), -a)
    assert np.allclose(wrist_twist(2 * du, 2 * dv, KV, KW), 2 * a)


def test_wrist_rotation_R_maps_wrist_coordinates_to_root():
    R = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    tw = rotate_twist(R, np.array([1.0, 0, 0, 0, 0, 1.0]))
    assert np.allclose(tw, [0, 1, 0, 0, 0, 1])


def make_source(clock, relative=False, **cfg):
    cfg.setdefault("damping", 1e-5)
    tp = FakeTouchpads(clock)
    tp.open()
    return tp, TouchpadCorrection(
        tp, LinearModel(), TouchpadMappingConfig(**cfg), relative=relative
    )


def test_T4_moves_only_the_last_two_joints_with_the_configured_gain():
    clock = SimClock()
    _, src = make_source(clock)
    du, dv = pads(u4=10, v4=-4)
    dq = src.joint_increment(np.zeros(7), du, dv)
    assert np.allclose(dq[:5], 0)
    assert dq[5:] == pytest.approx([KW * 10, -KW * 4])
    _, src_v = make_source(clock, hand_gain="k_v", k_v_hand=5e-3)
    assert src_v.joint_increment(np.zeros(7), du, dv)[5:] == pytest.approx([5e-2, -2e-2])


def test_literal_delta_eps_moves_the_target_to_f_of_theta_plus_thetadot_dt():
    clock = SimClock()
    tp, src = make_source(clock)
    model = LinearModel()
    q = np.full(7, 0.1)
    target = pose_add(model.fk(q), [0.003, 0, 0, 0, 0, 0, 0])  # the arm lags its target a bit
    tp.slide(*pads(u0=20, u2=20))  # agree along the arm: translate along wrist z
    eps = src.correction(clock.now_ns(), q, target)
    assert eps is not None and src.touching
    moved = pose_add(target, eps)
    expected = model.fk(q + src.last_dq)
    assert np.allclose(moved, expected, atol=1e-12)
    # the wrist part of the solve realises the commanded translation (-2 k_v 20 along z)
    assert np.allclose(expected[:3] - model.fk(q)[:3], [0, 0, -2 * KV * 20], atol=1e-5)


def test_no_slide_no_correction_and_stale_pads_raise():
    clock = SimClock()
    tp, src = make_source(clock)
    assert src.correction(clock.now_ns(), np.zeros(7), LinearModel().fk(np.zeros(7))) is None
    assert not src.touching
    tp.frozen = True
    clock.advance_s(1.0)
    with pytest.raises(StaleDataError):
        src.correction(clock.now_ns(), np.zeros(7), LinearModel().fk(np.zeros(7)))


def test_relative_mode_is_independent_of_the_tracking_error():
    clock = SimClock()
    tp, _ = make_source(clock)
    src = TouchpadCorrection(tp, LinearModel(), TouchpadMappingConfig(damping=1e-5), relative=True)
    q = np.zeros(7)
    far_target = pose_add(LinearModel().fk(q), [0.05, 0, 0, 0, 0, 0, 0])
    tp.slide(*pads(v0=-10, v2=10))
    eps = src.correction(clock.now_ns(), q, far_target)
    assert eps[0] == pytest.approx(2 * KV * 10, rel=1e-3)
    assert np.allclose(eps[1:], 0, atol=1e-6)


# -- skin classes ------------------------------------------------------------------------------
def test_skin_classes_pairs_are_opposite_and_null_is_zero():
    R = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()
    inc = {name: skin_class_increment(i, R, 0.01, 0.05) for i, name in enumerate(SKIN_CLASSES)}
    for a, b in [("forward", "back"), ("up", "down"), ("in", "out"), ("roll_out", "roll_in")]:
        assert np.allclose(inc[a], -inc[b])
        assert np.linalg.norm(inc[a]) == pytest.approx(0.01 if "roll" not in a else 0.05)
    assert np.allclose(inc["null"], 0)
    for name in ("forward", "up", "out"):
        assert np.allclose(inc[name][3:], 0)
    assert np.allclose(inc["roll_out"][:3], 0)
    # the three translation directions are orthogonal and expressed in the root frame
    dirs = np.array([inc["forward"][:3], inc["up"][:3], inc["out"][:3]])
    assert np.allclose(dirs @ dirs.T, np.eye(3) * 1e-4)


def test_skin_roll_out_turns_the_top_toward_the_outside_on_both_arms():
    for side in ("right", "left"):
        w = skin_class_increment(SKIN_CLASSES.index("roll_out"), np.eye(3), 0.01, 0.1, side=side)
        up = skin_class_increment(SKIN_CLASSES.index("up"), np.eye(3), 1.0, 0.1, side=side)[:3]
        out = skin_class_increment(SKIN_CLASSES.index("out"), np.eye(3), 1.0, 0.1, side=side)[:3]
        rotated_up = Rotation.from_rotvec(w[3:]).apply(up)
        assert float(np.dot(rotated_up - up, out)) > 0
    # both arms: 'out' is the forearm frame's +y (mirrored frames), forward is mirrored in x
    right = [skin_class_increment(i, np.eye(3), 1.0, 0.1, side="right") for i in range(8)]
    left = [skin_class_increment(i, np.eye(3), 1.0, 0.1, side="left") for i in range(8)]
    assert np.allclose(right[5], left[5])
    assert right[0][0] == pytest.approx(-left[0][0]) and right[0][2] == pytest.approx(left[0][2])


def test_skin_bad_label_is_a_clear_error():
    with pytest.raises(ValueError, match="0..8"):
        skin_class_increment(9, np.eye(3), 0.01, 0.05)
    with pytest.raises(ValueError, match="3, 3"):
        skin_class_increment(0, np.eye(4), 0.01, 0.05)


def test_increment_to_pose_turns_about_root_axes_and_translates():
    from tpc_hw.control.mapping import increment_to_pose

    q0 = Rotation.from_euler("xyz", [0.2, -0.4, 0.9])
    pose = np.concatenate([[0.1, -0.2, 0.3], q0.as_quat(scalar_first=True)])
    inc = np.array([0.01, 0.0, -0.02, 0.0, 0.0, 0.1])
    new = pose_add(pose, increment_to_pose(pose, inc))
    assert np.allclose(new[:3], pose[:3] + inc[:3])
    turned = Rotation.from_quat(new[3:], scalar_first=True)
    assert np.allclose((turned * q0.inv()).as_rotvec(), [0, 0, 0.1], atol=1e-12)
    assert np.allclose(increment_to_pose(pose, np.zeros(6)), 0)
