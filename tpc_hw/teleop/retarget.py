"""Human arm angles -> iCub arm joint targets (the mapping table: signs, offsets, limits).

Input: the 7 human angles of :mod:`tpc_hw.teleop.human_arm` (rad, order ``ANGLE_NAMES``,
anatomical signs, same meaning for both sides). Output: the 7 iCub arm joints (rad), order
``shoulder_pitch shoulder_roll shoulder_yaw elbow wrist_prosup wrist_pitch wrist_yaw``
(control board ``right_arm``/``left_arm``, first 7 joints; reference ``xsens_xbus.md`` §7.4).

The iCub arm has the same axis sequence as the human-angle decomposition: shoulder pitch
(lateral axis), roll (forward), yaw (long axis) = ZXY; elbow (lateral) then prosup (long axis);
wrist pitch (forward axis in the zero pose) then yaw (lateral) = XZY. In the zero
configuration the iCub arm hangs with the palm towards the body, which is the N-pose, so all
offsets are zero. Two differences remain, both taken from the iCub URDF (icub-models
``iCubGazeboV2_5``) and checked by ``tests/teleop/test_retarget.py`` with pinocchio:

* signs: ``shoulder_pitch = -flexion`` (the arm goes forward for negative pitch) and
  ``wrist_yaw = -deviation``; the other joints have sign +1. The shoulder, elbow and prosup
  signs agree with the published MVN -> iCub mapping (§7.3, Penco et al.);
* the iCub shoulder pitch/roll axes are turned 15 deg about the vertical relative to the
  torso. :class:`Retargeting` expresses the human shoulder rotation in that turned frame
  (``shoulder_frame_yaw_rad``) before reading pitch/roll/yaw, so that the robot's upper arm,
  forearm and hand take exactly the teacher's segment orientations (up to the constant frame
  conventions of the links), instead of a 15 deg-skewed copy.

Modes (as in the INRIA retargeting, §7.3): ``"absolute"`` (robot joints follow the human
angles), ``"delta"`` (robot start pose + (human - human at the first sample)). Every output is
clamped ``margin_rad`` inside the joint limits: the arm device's own limits
(:meth:`Retargeting.for_arm`, the same set the IK and the safety supervisor read), or the default
limits of the iCub v2.5 model (:mod:`tpc_hw.robot.models`) without a device.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from tpc_hw.robot.limits import ARM_JOINTS
from tpc_hw.robot.models import DEFAULT_MODEL, device_side, robot_model
from tpc_hw.samples import JointLimits
from tpc_hw.teleop.human_arm import (
    ANGLE_NAMES,
    Side,
    arm_kernel,
    euler_zxy,
    rot_x,
    rot_y,
    rot_z,
)

ICUB_ARM_JOINTS = ARM_JOINTS
"""The 7 iCub arm joints (no side prefix), control-board order (:mod:`tpc_hw.robot.limits`)."""

SHOULDER_FRAME_YAW_RAD = float(np.deg2rad(15.0))
"""Yaw of the iCub shoulder pitch/roll axes relative to the torso (right arm; left: minus)."""

@dataclass(frozen=True)
class MappingRow:
    """``q_icub[joint] = sign * human[source] + offset`` (rad)."""

    joint: str
    source: str
    sign: float
    offset: float = 0.0


DEFAULT_TABLE: tuple[MappingRow, ...] = (
    MappingRow("shoulder_pitch", "shoulder_flexion", -1.0),
    MappingRow("shoulder_roll", "shoulder_abduction", 1.0),
    MappingRow("shoulder_yaw", "shoulder_rotation", 1.0),
    MappingRow("elbow", "elbow_flexion", 1.0),
    MappingRow("wrist_prosup", "forearm_pronation", 1.0),
    MappingRow("wrist_pitch", "wrist_flexion", 1.0),
    MappingRow("wrist_yaw", "wrist_deviation", -1.0),
)


@dataclass
class Retargeting:
    """Maps human arm angles (7,) rad to iCub arm joint targets (7,) rad for one side.

    ``limits``: the robot's :class:`JointLimits`, one per mapped joint (default: the
    iCub v2.5 model's, :func:`tpc_hw.robot.models.robot_model`; an arm's: :meth:`for_arm`);
    ``margin_rad``: targets stay that far inside the limits (INRIA: 1 deg);
    ``mode``: ``"absolute"`` or ``"delta"`` (needs ``q_start`` or uses the first output of
    the absolute mapping as the start); ``shoulder_frame_yaw_rad``: ``None`` = the iCub value
    (15 deg, mirrored for the left arm), 0 = read the shoulder angles in the torso frame.
    """

    side: Side = "right"
    table: tuple[MappingRow, ...] = DEFAULT_TABLE
    limits: JointLimits | None = None
    margin_rad: float = float(np.deg2rad(1.0))
    mode: Literal["absolute", "delta"] = "absolute"
    q_start: np.ndarray | None = None
    shoulder_frame_yaw_rad: float | None = None
    _human0: np.ndarray | None = field(default=None, init=False, repr=False)
    last_clamped: np.ndarray = field(
        default_factory=lambda: np.zeros(len(ICUB_ARM_JOINTS), bool), init=False
    )

    def __post_init__(self) -> None:
        if self.side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {self.side!r}")
        if self.mode not in ("absolute", "delta"):
            raise ValueError(f"mode must be 'absolute' or 'delta', got {self.mode!r}")
        if self.limits is None:
            self.limits = robot_model(DEFAULT_MODEL).default_limits(self.side)
        if len(self.limits.q_min) != len(ICUB_ARM_JOINTS):
            raise ValueError(
                f"limits are for {len(self.limits.q_min)} joints {tuple(self.limits.names)}, "
                f"the table maps the {len(ICUB_ARM_JOINTS)} of {self.joint_names}"
            )
        joints = [r.joint for r in self.table]
        if sorted(joints) != sorted(ICUB_ARM_JOINTS) or len(joints) != len(ICUB_ARM_JOINTS):
            raise ValueError(f"the table must map each of {ICUB_ARM_JOINTS} once, got {joints}")
        for r in self.table:
            if r.source not in ANGLE_NAMES:
                raise ValueError(f"unknown human angle {r.source!r}; expected one of {ANGLE_NAMES}")
        self._rows = sorted(self.table, key=lambda r: ICUB_ARM_JOINTS.index(r.joint))
        self._src = np.array([ANGLE_NAMES.index(r.source) for r in self._rows])
        self._sign = np.array([r.sign for r in self._rows], dtype=float)
        self._offset = np.array([r.offset for r in self._rows], dtype=float)
        if self.shoulder_frame_yaw_rad is None:
            s = 1.0 if self.side == "right" else -1.0
            self.shoulder_frame_yaw_rad = s * SHOULDER_FRAME_YAW_RAD
        if self.q_start is not None:
            self.q_start = np.asarray(self.q_start, dtype=float).reshape(len(ICUB_ARM_JOINTS))
        self._s = 1.0 if self.side == "right" else -1.0
        self._bounds: tuple[JointLimits, np.ndarray, np.ndarray] | None = None

    @classmethod
    def for_arm(cls, arm: Any, **kwargs: Any) -> Retargeting:
        """The retargeting of an (open) arm device: its side and its own ``limits``."""
        return cls(side=device_side(arm), limits=arm.limits, **kwargs)

    @property
    def joint_names(self) -> tuple[str, ...]:
        prefix = "r_" if self.side == "right" else "l_"
        return tuple(prefix + n for n in ICUB_ARM_JOINTS)

    def reset(self) -> None:
        """Forget the reference human pose of ``"delta"`` mode (next call takes a new one)."""
        self._human0 = None

    def in_robot_shoulder_frame(self, human: np.ndarray) -> np.ndarray:
        """The human angles with the shoulder rotation re-read in the robot's shoulder frame
        (``Ry(yaw)^T R_sh Ry(yaw)``, y = the trunk's vertical; elbow and wrist unchanged)."""
        a = np.array(human, dtype=float)  # a copy
        yaw = float(self.shoulder_frame_yaw_rad or 0.0)
        k = arm_kernel()
        if k is not None and a.shape == (len(ANGLE_NAMES),):
            out = np.empty(len(ANGLE_NAMES))
            if k.shoulder_frame_into(a, self._s, yaw, out, k.FUSED) == k.OK:
                return out  # the bits of the numpy lines below (a kernel; NaN: below)
        if yaw == 0.0:
            return a
        s = 1.0 if self.side == "right" else -1.0
        turn = rot_y(yaw)
        r_sh = turn.T @ rot_z(a[0]) @ rot_x(-s * a[1]) @ rot_y(s * a[2]) @ turn
        e = euler_zxy(r_sh)
        a[:3] = e[0], -s * e[1], s * e[2]
        return a

    def unclamped(self, human: np.ndarray) -> np.ndarray:
        """The table applied without limits or delta mode (rad)."""
        q = self._kernel_map(human, clamp=False)
        if q is not None:
            return q
        h = self.in_robot_shoulder_frame(_check7(human))
        return self._sign * h[self._src] + self._offset

    def _kernel_map(self, human: np.ndarray, clamp: bool) -> np.ndarray | None:
        """:meth:`unclamped` (then :meth:`clamp` if ``clamp``) in one compiled kernel
        (:func:`tpc_hw.teleop.arm_kernel.retarget_into`, the same bits); None where the
        kernel cannot run (the numpy path then gives the result or the error)."""
        k = arm_kernel()
        h = np.array(human, dtype=float)
        if k is None or h.shape != (len(ANGLE_NAMES),):
            return None
        lim = self.limits
        assert lim is not None
        if self._bounds is None or self._bounds[0] is not lim:  # private contiguous copies
            self._bounds = (lim, np.array(lim.q_min, dtype=float),
                            np.array(lim.q_max, dtype=float))
        q = np.empty(len(ICUB_ARM_JOINTS))
        clamped = np.zeros(len(ICUB_ARM_JOINTS), dtype=bool)
        status = k.retarget_into(
            h, self._s, float(self.shoulder_frame_yaw_rad or 0.0), self._src, self._sign,
            self._offset, self._bounds[1], self._bounds[2], float(self.margin_rad), clamp, q,
            clamped, k.FUSED,
        )
        if status != k.OK:
            return None
        if clamp:
            self.last_clamped = clamped
        return q

    def __call__(self, human: np.ndarray) -> np.ndarray:
        """iCub joint targets (7,) rad for the human angles (7,) rad, clamped to the limits."""
        if self.mode == "absolute":
            q = self._kernel_map(human, clamp=True)
            if q is not None:
                return q
        q = self.unclamped(human)
        if self.mode == "delta":
            if self._human0 is None:
                self._human0 = q.copy()
                if self.q_start is None:
                    self.q_start = q.copy()
            q = self.q_start + (q - self._human0)
        return self.clamp(q)

    def clamp(self, q: np.ndarray) -> np.ndarray:
        """Clamp ``q`` (rad, per joint) ``margin_rad`` inside the limits; sets ``last_clamped``."""
        assert self.limits is not None
        lo = self.limits.q_min + self.margin_rad
        hi = self.limits.q_max - self.margin_rad
        out = np.clip(q, lo, hi)
        self.last_clamped = out != q
        return out


def _check7(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (len(ANGLE_NAMES),) or not np.all(np.isfinite(a)):
        raise ValueError(f"expected {len(ANGLE_NAMES)} finite human angles (rad), got {a!r}")
    return a
