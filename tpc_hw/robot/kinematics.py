"""Forward kinematics and Jacobians of one 7-DoF iCub arm (pinocchio + icub-models).

The full-body URDF of ``icub-models`` (default ``iCubGazeboV2_5``) is parsed once per process
and reduced with :func:`pinocchio.buildReducedModel` to the seven joints of one arm; the torso
is locked at ``torso_q`` (rad, order :data:`TORSO_JOINTS`, the iCub torso control-board order)
and every other joint at zero. Everything is expressed in the robot root frame ``root_link``
(iCub convention: x backwards, y towards the robot's right arm, z up; the origin is in the
pelvis).

Poses are 7-D ``[x, y, z, qw, qx, qy, qz]``: position in m, unit quaternion wxyz with ``qw >= 0``
(the hemisphere is fixed so that equal orientations give equal vectors). Jacobians are (6, 7):
linear velocity of the frame origin (m/s) then angular velocity (rad/s), both in root axes
(pinocchio ``LOCAL_WORLD_ALIGNED``).

Frames (names for the right arm, ``l_`` for the left):

* hand / end effector: ``r_hand_dh_frame`` (the iKin / Cartesian-controller end effector, in
  the palm); pass ``ee_frame="r_hand"`` for the URDF link frame.
* wrist: ``r_forearm_dh_frame``: moves with the first five joints (through ``wrist_prosup``),
  origin at the wrist centre, its y axis along the forearm (sign differs between the arms: use
  :meth:`ArmModel.forearm_axis`).
  This is the frame of the touchpads T0..T3 (they ring the forearm near the wrist, 002 §2.3).
* forearm: ``r_forearm``, the URDF link that the forearm skin patches
  (``r_forearm_skin_*`` frames of the URDF) are attached to. Same motion as the wrist frame.

An :class:`ArmModel` owns one ``pinocchio.Data``: it is not thread-safe; use one per thread
(:meth:`ArmModel.copy`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from tpc_hw.robot.kinematics_kernel import chain_pass
from tpc_hw.robot.limits import Side, arm_joint_names, icub_arm_limits, side_prefix
from tpc_hw.samples import JointLimits

DEFAULT_ROBOT = "iCubGazeboV2_5"
ROOT_FRAME = "root_link"
TORSO_JOINTS: tuple[str, ...] = ("torso_yaw", "torso_roll", "torso_pitch")
"""Order of ``torso_q`` (the iCub ``torso`` control board's joints 0, 1, 2)."""

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@functools.lru_cache(maxsize=4)
def _full_model(robot: str) -> pin.Model:
    import icub_models

    path = icub_models.get_model_file(robot)
    return pin.buildModelFromUrdf(str(path))


def urdf_path(robot: str = DEFAULT_ROBOT) -> str:
    """Path of the icub-models URDF of ``robot``."""
    import icub_models

    return str(icub_models.get_model_file(robot))


# -- pose helpers ------------------------------------------------------------------------------
_XYZQUAT_TO_POSE = np.array([0, 1, 2, 6, 3, 4, 5])


def quat_wxyz_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit quaternion wxyz (4,) with ``qw >= 0`` of a rotation matrix (3, 3)."""
    return pose_from_placement(np.zeros(3), R)[3:]


def rotation_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion wxyz (normalised here; ValueError if ~zero)."""
    w, x, y, z = np.asarray(q, dtype=float).tolist()
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 1e-9 or not math.isfinite(n):
        raise ValueError(f"not a quaternion: {q!r}")
    return pin.Quaternion(w / n, x / n, y / n, z / n).toRotationMatrix()


def pose_from_placement(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """7-D pose ``[x, y, z, qw, qx, qy, qz]`` from position (3,) m and rotation (3, 3)."""
    out = pin.SE3ToXYZQUAT(pin.SE3(R, p))[_XYZQUAT_TO_POSE]
    if out[3] < 0:
        out[3:] = -out[3:]
    return out


def pose_error(target: np.ndarray, p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """6-D error from the current placement (p, R) to a 7-D target pose, root frame.

    ``[x_t - p (m), log3(R_t R^T) (rad)]``: the rotation vector taking the current orientation
    to the target's, in root axes (so it pairs with the angular rows of the Jacobian).
    """
    target = np.asarray(target, dtype=float)
    e = np.empty(6)
    e[:3] = target[:3] - p
    e[3:] = pin.log3(rotation_from_quat_wxyz(target[3:]) @ R.T)
    return e


def _pack_chain(model: pin.Model, frame_id: int, wrist_id: int) -> np.ndarray | None:
    """The chain of ``frame_id`` packed as :mod:`tpc_hw.robot.kinematics_kernel` reads it
    (joint placements, unit axes, the frame's and the wrist frame's placements); None unless
    every joint is revolute (one axis, nq 1) and joint i's parent is joint i - 1."""
    aligned = {"JointModelRX": 1, "JointModelRY": 2, "JointModelRZ": 3}
    n = model.njoints - 1
    frame = model.frames[frame_id]
    if frame.parentJoint != n:
        return None
    wrist = model.frames[wrist_id]
    if not 1 <= wrist.parentJoint <= n:
        return None
    chain = np.zeros((n + 2, 6, 3))
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        if model.parents[j] != j - 1 or joint.nq != 1 or joint.idx_q != j - 1:
            return None
        if kind == "JointModelRevoluteUnaligned":
            axis = np.asarray(joint.extract().axis, dtype=float)
        elif kind in aligned:
            axis = np.zeros(3)
            axis[aligned[kind] - 1] = 1.0
            chain[j - 1, 5, 0] = aligned[kind]
        else:
            return None
        placement = model.jointPlacements[j]
        chain[j - 1, :3] = placement.rotation
        chain[j - 1, 3] = placement.translation
        chain[j - 1, 4] = axis
    chain[n, :3] = frame.placement.rotation
    chain[n, 3] = frame.placement.translation
    chain[n + 1, :3] = wrist.placement.rotation
    chain[n + 1, 3] = wrist.placement.translation
    chain[n + 1, 5, 0] = wrist.parentJoint - 1
    return chain


class ArmModel:
    """Kinematics of one iCub arm: ``fk``, ``jacobian``, frame orientations.

    ``side``: ``"right"`` or ``"left"``. ``torso_q``: torso joints (rad), order
    :data:`TORSO_JOINTS`, fixed for the life of the model. ``robot``: an icub-models name.
    ``limits``: joint limits (default :func:`~tpc_hw.robot.limits.icub_arm_limits`).
    """

    def __init__(
        self,
        side: Side = "right",
        torso_q: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        robot: str = DEFAULT_ROBOT,
        ee_frame: str | None = None,
        limits: JointLimits | None = None,
    ) -> None:
        p = side_prefix(side)
        self.side: Side = side
        self.robot = robot
        self.torso_q = tuple(float(v) for v in torso_q)
        if len(self.torso_q) != 3:
            names = ", ".join(TORSO_JOINTS)
            raise ValueError(f"torso_q must have 3 values ({names}), got {torso_q!r}")
        self._joint_names = arm_joint_names(side)
        self._limits = limits if limits is not None else icub_arm_limits(side)
        full = _full_model(robot)
        q_ref = pin.neutral(full)
        for name, value in zip(TORSO_JOINTS, self.torso_q, strict=True):
            jid = full.getJointId(name)
            q_ref[full.idx_qs[jid]] = value
        keep = set(self._joint_names)
        missing = keep - set(full.names)
        if missing:
            raise ValueError(f"{robot}: URDF has no joint(s) {sorted(missing)}")
        lock = [jid for jid in range(1, full.njoints) if full.names[jid] not in keep]
        self.model: pin.Model = pin.buildReducedModel(full, lock, q_ref)
        if tuple(self.model.names[1:]) != self._joint_names:
            got = tuple(self.model.names[1:])
            raise RuntimeError(f"reduced model joint order {got} unexpected")
        self.data: pin.Data = self.model.createData()
        self.ee_frame = ee_frame or f"{p}_hand_dh_frame"
        self.wrist_frame = f"{p}_forearm_dh_frame"
        self.forearm_frame = f"{p}_forearm"
        for f in (self.ee_frame, self.wrist_frame, self.forearm_frame, ROOT_FRAME):
            if not self.model.existFrame(f):
                raise ValueError(f"{robot}: no frame {f!r}")
        self._ee = self.model.getFrameId(self.ee_frame)
        self._wrist = self.model.getFrameId(self.wrist_frame)
        self._forearm = self.model.getFrameId(self.forearm_frame)
        self._last_pass: tuple[list[float], np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None
        self._last_pass = None  # (q, p, R, J, R_wrist) of the last fk_jacobian
        self.chain: np.ndarray | None = _pack_chain(self.model, self._ee, self._wrist)
        """The hand frame's chain packed for :mod:`tpc_hw.robot.kinematics_kernel`
        (``chain_pose(chain, q, out)`` is :meth:`fk` compiled); None if the reduced model is
        not a serial chain of revolute joints."""
        self.use_kernel = True
        """:meth:`fk_jacobian` (the control cycle's pass) by the compiled chain (the same
        numbers as pinocchio's); False: by pinocchio."""
        if self.chain is not None:  # compile (or load numba's cache) now, not in a cycle
            self._pass(np.zeros(self.chain.shape[0] - 2))
        # root_link is the URDF root: fixed to the pinocchio universe by the identity.
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        root = self.data.oMf[self.model.getFrameId(ROOT_FRAME)]
        if not root.isIdentity(1e-12):
            raise RuntimeError(f"{robot}: {ROOT_FRAME} is not the model's world frame")

    def copy(self) -> ArmModel:
        """A model sharing nothing mutable with this one (for another thread)."""
        other = object.__new__(ArmModel)
        other.__dict__.update(self.__dict__)
        other.data = self.model.createData()
        return other

    # -- properties ----------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._joint_names

    @property
    def limits(self) -> JointLimits:
        return self._limits

    @property
    def nq(self) -> int:
        return 7

    # -- kinematics ------------------------------------------------------------------------------
    def _fk(self, q: np.ndarray) -> None:
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))

    def placement(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand position (3,) m and rotation (3, 3) in the root frame."""
        self._fk(q)
        M = pin.updateFramePlacement(self.model, self.data, self._ee)
        return M.translation.copy(), M.rotation.copy()

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Hand pose ``[x, y, z, qw, qx, qy, qz]`` (m, wxyz) in the root frame."""
        p, R = self.placement(q)
        return pose_from_placement(p, R)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Hand Jacobian (6, 7): linear (m/s) then angular (rad/s) velocity, root axes."""
        q = np.asarray(q, dtype=float)
        return pin.computeFrameJacobian(self.model, self.data, q, self._ee, _LWA)

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hand position (3,), rotation (3, 3) and Jacobian (6, 7) from one kinematics pass.

        The pass is kept (with the wrist rotation of the same pass, ~1 us) for a
        :meth:`touch_kinematics` at the same ``q``: the control cycle's kinematics then serve
        the touch mapping too. The returned arrays are shared with it: read them only."""
        q = np.asarray(q, dtype=float)
        p, R, J, R_w = self._pass(q)
        self._last_pass = (q.tolist(), p, R, J, R_w)
        return p, R, J

    def _pass(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hand position, rotation, Jacobian and wrist rotation at ``q`` (new C-order arrays):
        by :func:`~tpc_hw.robot.kinematics_kernel.chain_pass` (one compiled call, pinocchio's
        arithmetic) when the model packs as a chain and ``use_kernel``, else by pinocchio."""
        if self.use_kernel and self.chain is not None and q.shape == (self.chain.shape[0] - 2,):
            p, R, J, R_w = np.empty(3), np.empty((3, 3)), np.empty((6, 7)), np.empty((3, 3))
            chain_pass(self.chain, np.ascontiguousarray(q), p, R, J, R_w)
            return p, R, J, R_w
        J = pin.computeFrameJacobian(self.model, self.data, q, self._ee, _LWA)
        M = self.data.oMf[self._ee]
        R_w = pin.updateFramePlacement(self.model, self.data, self._wrist).rotation.copy()
        return M.translation.copy(), M.rotation.copy(), np.ascontiguousarray(J), R_w

    def touch_kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the touch mapping M needs at ``q``, from one kinematics pass: the hand pose
        (7,) (as :meth:`fk`), the wrist rotation (3, 3) (as :meth:`wrist_rotation`) and the
        hand Jacobian (6, 7) (as :meth:`jacobian`); from the last :meth:`fk_jacobian` pass if
        that was at the same ``q``."""
        q = np.asarray(q, dtype=float)
        last = self._last_pass
        if last is not None and last[0] == q.tolist():
            return pose_from_placement(last[1], last[2]), last[4], last[3]
        J = pin.computeFrameJacobian(self.model, self.data, q, self._ee, _LWA)
        M = self.data.oMf[self._ee]
        R_w = pin.updateFramePlacement(self.model, self.data, self._wrist).rotation.copy()
        return pose_from_placement(M.translation, M.rotation), R_w, J

    def frame_pose(self, frame: str, q: np.ndarray) -> np.ndarray:
        """7-D pose of any frame of the reduced model (e.g. ``r_forearm_skin_0``), root frame."""
        if not self.model.existFrame(frame):
            raise ValueError(f"no frame {frame!r} in the {self.side} arm model")
        self._fk(q)
        M = pin.updateFramePlacement(self.model, self.data, self.model.getFrameId(frame))
        return pose_from_placement(M.translation, M.rotation)

    def _rotation(self, fid: int, q: np.ndarray) -> np.ndarray:
        self._fk(q)
        return pin.updateFramePlacement(self.model, self.data, fid).rotation.copy()

    def forearm_rotation(self, q: np.ndarray) -> np.ndarray:
        """Orientation (3, 3) of the forearm link frame (``r_forearm``) in the root frame."""
        return self._rotation(self._forearm, q)

    def wrist_rotation(self, q: np.ndarray) -> np.ndarray:
        """Orientation (3, 3) of the wrist frame (``r_forearm_dh_frame``) in the root frame."""
        return self._rotation(self._wrist, q)

    def forearm_axis(self, q: np.ndarray) -> np.ndarray:
        """Unit vector (3,) along the forearm (wrist_prosup axis), elbow to wrist, root frame."""
        q = np.asarray(q, dtype=float)
        J = pin.computeFrameJacobian(self.model, self.data, q, self._wrist, _LWA)
        axis = J[3:, 4] / np.linalg.norm(J[3:, 4])  # angular column of wrist_prosup
        elbow_to_wrist = (
            self.data.oMf[self._wrist].translation
            - pin.updateFramePlacement(self.model, self.data, self._forearm).translation
        )
        return axis if axis @ elbow_to_wrist >= 0 else -axis
