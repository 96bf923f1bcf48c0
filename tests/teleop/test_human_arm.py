"""Human arm angles <-> segment orientations, and the N-pose calibration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.teleop.human_arm import (
    ANGLE_NAMES,
    R_BT,
    HumanArm,
    NPoseCalibration,
    euler_xzy,
    euler_zxy,
    exp_rotvec,
    log_rotvec,
    matrix_to_quat,
    quat_to_matrices,
    rot_to_quat,
    rz,
)

SIDES = ["right", "left"]
# anatomical ranges (rad) well inside the Euler domains (abduction < 90 deg)
LO = np.deg2rad([-60, -30, -60, 0, -80, -70, -25])
HI = np.deg2rad([170, 85, 80, 145, 80, 80, 30])


def _random_angles(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(LO, HI, (n, 7))


@pytest.mark.parametrize("side", SIDES)
def test_forward_inverse_round_trip(side: str) -> None:
    arm = HumanArm(side)
    for a in _random_angles(np.random.default_rng(0), 300):
        back = arm.angles_from_segments(arm.segment_orientations(a))
        np.testing.assert_allclose(back, a, atol=1e-9)
        np.testing.assert_allclose(arm.residuals(arm.segment_orientations(a)), 0.0, atol=1e-9)


@pytest.mark.parametrize("side", SIDES)
def test_npose_is_all_zero(side: str) -> None:
    arm = HumanArm(side)
    segs = arm.segment_orientations(np.zeros(7))
    assert all(segs[i].magnitude() < 1e-12 for i in range(3))


def _body(arm: HumanArm, angles: np.ndarray, seg: int, vec: tuple[float, ...]) -> np.ndarray:
    """A segment-frame vector in the body frame (x forward, y left, z up)."""
    return (R_BT * arm.segment_orientations(angles)[seg]).apply(np.asarray(vec, dtype=float))


@pytest.mark.parametrize("side", SIDES)
def test_angle_signs_mean_what_the_names_say(side: str) -> None:
    arm = HumanArm(side)
    lateral = -1.0 if side == "right" else 1.0  # body y of the arm's outer side
    down = (0.0, -1.0, 0.0)  # along a segment, away from its proximal joint

    def pose(**kw: float) -> np.ndarray:
        a = np.zeros(7)
        for k, v in kw.items():
            a[ANGLE_NAMES.index(k)] = v
        return a

    # shoulder flexion: the arm goes forward; abduction: outward
    assert _body(arm, pose(shoulder_flexion=0.5), 0, down)[0] > 0.4
    assert _body(arm, pose(shoulder_abduction=0.5), 0, down)[1] * lateral > 0.4
    # elbow flexion: the forearm goes forward when the arm hangs
    assert _body(arm, pose(elbow_flexion=0.5), 1, down)[0] > 0.4
    # internal rotation with the elbow at 90 deg: the forearm swings towards the body
    fa = _body(arm, pose(elbow_flexion=np.pi / 2, shoulder_rotation=0.5), 1, down)
    assert fa[1] * lateral < -0.4
    # pronation with the elbow at 90 deg: the palm (medial in the N-pose) turns down
    palm_dir = (0.0, 0.0, -1.0) if side == "right" else (0.0, 0.0, 1.0)
    palm = _body(arm, pose(elbow_flexion=np.pi / 2, forearm_pronation=0.5), 2, palm_dir)
    assert palm[2] < -0.4
    # wrist flexion: the hand moves to the palm side (medial); radial deviation: thumb (forward)
    assert _body(arm, pose(wrist_flexion=0.5), 2, down)[1] * lateral < -0.4
    assert _body(arm, pose(wrist_deviation=0.3), 2, down)[0] > 0.25


def _sensor_quats(arm: HumanArm, angles: np.ndarray, heading: float, mounts: Rotation
                  ) -> np.ndarray:
    world = arm.world_orientations(angles, heading)
    return np.array([rot_to_quat(world[i] * mounts[i]) for i in range(3)])


@pytest.mark.parametrize("side", SIDES)
def test_npose_calibration_recovers_angles_with_any_mounting(side: str) -> None:
    rng = np.random.default_rng(4)
    arm = HumanArm(side)
    mounts = Rotation.random(3, random_state=5)  # sensors strapped on any way
    heading = 2.1
    cal = NPoseCalibration.from_npose(
        _sensor_quats(arm, np.zeros(7), heading, mounts), side=side, heading_rad=heading
    )
    for a in _random_angles(rng, 50):
        got = cal.angles(_sensor_quats(arm, a, heading, mounts))
        np.testing.assert_allclose(got, a, atol=1e-9)


def test_heading_from_the_upper_arm_sensor_axis() -> None:
    arm = HumanArm("right")
    mounts = Rotation.concatenate([Rotation.identity(), Rotation.random(random_state=1),
                                   Rotation.random(random_state=2)])
    heading = -1.3
    cal = NPoseCalibration.from_npose(_sensor_quats(arm, np.zeros(7), heading, mounts))
    assert cal.heading_rad == pytest.approx(heading, abs=1e-9)
    a = np.deg2rad([40, 20, 10, 60, 30, 10, 5])
    np.testing.assert_allclose(cal.angles(_sensor_quats(arm, a, heading, mounts)), a, atol=1e-9)


def test_heading_error_mixes_flexion_into_abduction() -> None:
    # the documented limit of a one-pose calibration: a wrong heading skews the shoulder
    arm = HumanArm("right")
    mounts = Rotation.concatenate([Rotation.identity()] * 3)
    cal = NPoseCalibration.from_npose(_sensor_quats(arm, np.zeros(7), 0.0, mounts), heading_rad=0.3)
    a = np.deg2rad([60, 0, 0, 0, 0, 0, 0])
    got = cal.angles(_sensor_quats(arm, a, 0.0, mounts))
    assert abs(got[1]) > np.deg2rad(10)


def test_common_heading_drift_spares_elbow_and_wrist_and_realign_fixes_the_shoulder() -> None:
    arm = HumanArm("right")
    mounts = Rotation.random(3, random_state=9)
    cal = NPoseCalibration.from_npose(_sensor_quats(arm, np.zeros(7), 0.5, mounts), heading_rad=0.5)
    a = np.deg2rad([50, 20, 15, 70, 30, 20, 10])
    drifted = np.array([rot_to_quat(rz(0.2) * Rotation.from_quat(q, scalar_first=True))
                        for q in _sensor_quats(arm, a, 0.5, mounts)])
    got = cal.angles(drifted)
    np.testing.assert_allclose(got[3:], a[3:], atol=1e-9)  # relative rotations: invariant
    assert np.max(np.abs(got[:3] - a[:3])) > np.deg2rad(3)  # no trunk IMU: the shoulder sees it
    npose_drifted = np.array([rot_to_quat(rz(0.2) * Rotation.from_quat(q, scalar_first=True))
                              for q in _sensor_quats(arm, np.zeros(7), 0.5, mounts)])
    fixed = cal.realign_heading(npose_drifted)
    np.testing.assert_allclose(fixed.world_yaw, -0.2, atol=1e-9)
    np.testing.assert_allclose(fixed.angles(drifted), a, atol=1e-9)


@pytest.mark.parametrize(
    "bad",
    [np.zeros((2, 4)), np.full((3, 4), np.nan), np.ones((3, 4))],
    ids=["shape", "nan", "not-unit"],
)
def test_bad_readings_are_refused(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        NPoseCalibration.from_npose(bad)


def test_bad_angles_and_side_are_refused() -> None:
    with pytest.raises(ValueError):
        HumanArm("right").segment_orientations(np.zeros(6))
    with pytest.raises(ValueError):
        HumanArm("middle").segment_orientations(np.zeros(7))  # type: ignore[arg-type]


def test_numpy_fast_paths_equal_scipy() -> None:
    rots = Rotation.random(200, random_state=7)
    mats = rots.as_matrix()
    for m, r in zip(mats, rots, strict=True):
        np.testing.assert_allclose(euler_zxy(m), r.as_euler("ZXY"), atol=1e-9)
        np.testing.assert_allclose(euler_xzy(m), r.as_euler("XZY"), atol=1e-9)
    np.testing.assert_allclose(matrix_to_quat(mats), rot_to_quat(rots), atol=1e-12)
    np.testing.assert_allclose(quat_to_matrices(rot_to_quat(rots)), mats, atol=1e-12)
    small = np.random.default_rng(0).normal(0, 0.5, (50, 3))
    np.testing.assert_allclose(exp_rotvec(small), Rotation.from_rotvec(small).as_matrix(),
                               atol=1e-12)
    np.testing.assert_allclose(log_rotvec(exp_rotvec(small)), small, atol=1e-9)
    arm = HumanArm("left")
    a = np.deg2rad([30, 20, -10, 45, 20, -15, 5])
    np.testing.assert_allclose(arm.world_matrices(a, 0.4),
                               arm.world_orientations(a, 0.4).as_matrix(), atol=1e-12)
    mounts = Rotation.random(3, random_state=8)
    cal = NPoseCalibration.from_npose(_sensor_quats(arm, np.zeros(7), 0.4, mounts), side="left",
                                      heading_rad=0.4)
    q = _sensor_quats(arm, a, 0.4, mounts)
    np.testing.assert_allclose(cal.angles(q), arm.angles_from_segments(cal.segments_in_trunk(q)),
                               atol=1e-12)
