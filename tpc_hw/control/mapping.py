"""The touch mapping M: touchpad slides and skin movement classes -> pose increments.

Touchpads (001 Sec III-C1, 002 Sec 2.3). Pads T0..T3 encircle the forearm near the wrist, T4 is
on the back of the hand; each gives ``(du_k, dv_k)`` pixels since the previous read. M has two
parts that act separately:

1. wrist part (first 5 joints): the slides of T0..T3 (R^8) give a Cartesian velocity in wrist
   coordinates (:func:`wrist_twist`, the seed matrix), rotated to the root frame by the wrist
   rotation R: ``zdot = [R 0; 0 R] [k_v(-dv0+dv2), k_v(dv1-dv3), k_v(-du0-du1-du2-du3),
   k_w(-du0+du2), k_w(du1-du3), k_w(dv0+dv1+dv2+dv3)]``; joint velocities of joints 0..4 by
   damped least squares on the first 5 columns of the Jacobian.
2. hand part (last 2 joints): ``thetadot_{5,6} = [k_h du4, k_h dv4]`` (001 uses k_w, 002 writes
   k_v; :attr:`TouchpadMappingConfig.hand_gain` picks, default k_w).

The increment is ``delta_eps = f(theta + thetadot dt) - zhat`` with f the forward kinematics of
the whole arm and ``zhat`` the current target pose (see :class:`TouchpadCorrection`).

Pad coordinates. ``u`` runs along the forearm axis, ``v`` round it, each pad seen from outside.
Opposite pads (T0/T2, T1/T3) therefore see a physical slide across the arm with opposite ``v``
signs and a slide along the arm with the same ``u`` sign: slides that agree (same physical
direction on both sides) translate, slides that disagree (opposite directions) rotate.

Gains are in physical units per pixel so that M does not depend on the loop rate: ``k_v``
m/px, ``k_w`` and ``k_h`` rad/px (the papers' kappa = k / dt_capture, in m/s or rad/s per px).

Skin (003): 8 movement classes + null map to a fixed Cartesian step in the forearm frame
(:func:`skin_class_increment`). The ``DLS`` solve is three lines of numpy: no library needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.control.mapping_kernel import (
    check_touch_kernel,
    joint_increment_kernel,
    touch_correction_kernel,
    touch_increment_kernel,
)
from tpc_hw.control.poses import align_quat, normalize_pose
from tpc_hw.interfaces import TouchpadArray

# -- skin movement classes (003), order agreed with the tactile engineer -----------------------
SKIN_CLASSES: tuple[str, ...] = (
    "forward",
    "back",
    "up",
    "down",
    "in",
    "out",
    "roll_out",
    "roll_in",
    "null",
)
NULL_CLASS = 8

# Directions in the iCub forearm link frame (``r_forearm`` / ``l_forearm``, icub-models
# iCubGazeboV2_5, checked against ArmModel.forearm_axis): the forearm axis (elbow -> wrist) is
# tilted 15 deg from the frame's x axis; +y is lateral, pointing out of the body on both arms;
# "up" is up when the forearm points forward with the upper arm hanging (the reaching posture).
_C15, _S15 = 0.9659258262890683, 0.25881904510252074
_FOREARM_AXES: dict[str, dict[str, tuple[float, float, float]]] = {
    "right": {"forward": (-_C15, 0.0, _S15), "up": (_S15, 0.0, _C15), "out": (0.0, 1.0, 0.0)},
    "left": {"forward": (_C15, 0.0, _S15), "up": (-_S15, 0.0, _C15), "out": (0.0, 1.0, 0.0)},
}


def skin_class_increment(
    label: int,
    forearm_R: np.ndarray,
    step_m: float,
    step_rad: float,
    side: Literal["right", "left"] = "right",
) -> np.ndarray:
    """The Cartesian increment (6,) ``[dx, dy, dz (m), wx, wy, wz (rad)]`` of one skin class.

    ``label``: 0..8 in :data:`SKIN_CLASSES` order (8 = null -> zeros). ``forearm_R``: (3,3)
    orientation of the forearm frame in the robot root frame. Translations are ``step_m`` along
    the class direction; ``roll_out`` turns the top of the forearm toward the outside by
    ``step_rad`` about the forearm axis (``roll_in`` the opposite). Returned in the root frame.
    """
    if not 0 <= int(label) <= NULL_CLASS:
        raise ValueError(f"skin class label must be 0..8 ({', '.join(SKIN_CLASSES)}), got {label}")
    R = np.asarray(forearm_R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"forearm_R must be (3, 3), got {R.shape}")
    name = SKIN_CLASSES[int(label)]
    out = np.zeros(6)
    if name == "null":
        return out
    if side not in _FOREARM_AXES:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    axes = {k: np.array(v) for k, v in _FOREARM_AXES[side].items()}
    signed = {
        "forward": axes["forward"],
        "back": -axes["forward"],
        "up": axes["up"],
        "down": -axes["up"],
        "out": axes["out"],
        "in": -axes["out"],
    }
    if name in signed:
        out[:3] = R @ (step_m * signed[name])
        return out
    axis = np.cross(axes["up"], axes["out"])  # rotating 'up' toward 'out' about this axis
    sign = 1.0 if name == "roll_out" else -1.0
    out[3:] = R @ (sign * step_rad * axis)
    return out


def increment_to_pose(pose: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """The 7-D ``delta_eps`` that moves ``pose`` by a Cartesian ``increment`` (6,).

    ``increment`` = ``[dx, dy, dz (m), wx, wy, wz (rad)]`` in the root frame (e.g. from
    :func:`skin_class_increment`): the position moves by ``d``, the orientation turns by the
    rotation vector ``w`` about root axes (``q' = exp(w) q``). Returns ``pose' - pose`` (7,)
    with ``pose'`` in ``pose``'s quaternion hemisphere: ``pose + delta_eps`` is ``pose'``.
    """
    pose = np.asarray(pose, dtype=float)
    inc = np.asarray(increment, dtype=float)
    w = inc[3:]
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        dq = np.array([1.0, 0.0, 0.0, 0.0])
    else:
        dq = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * w / angle])
    q = pose[3:7] / np.linalg.norm(pose[3:7])
    a0, a1, a2, a3 = dq
    b0, b1, b2, b3 = q
    q_new = np.array(
        [
            a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
        ]
    )
    if float(q_new @ q) < 0.0:
        q_new = -q_new
    return np.concatenate([inc[:3], q_new - pose[3:7]])


# -- touchpads ---------------------------------------------------------------------------------
def wrist_twist(du: np.ndarray, dv: np.ndarray, k_v: float, k_w: float) -> np.ndarray:
    """The seed matrix of M (002 Sec 2.3): slides of T0..T3 -> (6,) twist in wrist coordinates.

    ``du``, ``dv``: pixels (at least 4 entries, T0..T3 used). Returns ``[v (3), w (3)]`` in the
    units of ``k_v`` (m per px) and ``k_w`` (rad per px) times pixels, i.e. a displacement.
    """
    du = np.asarray(du, dtype=float).tolist()  # plain floats: 16 indexings, no numpy scalars
    dv = np.asarray(dv, dtype=float).tolist()
    return np.array(
        [
            k_v * (-dv[0] + dv[2]),
            k_v * (dv[1] - dv[3]),
            k_v * (-du[0] - du[1] - du[2] - du[3]),
            k_w * (-du[0] + du[2]),
            k_w * (du[1] - du[3]),
            k_w * (dv[0] + dv[1] + dv[2] + dv[3]),
        ]
    )


def rotate_twist(R: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """``[R 0; 0 R] twist``: a twist in a frame with orientation R, expressed in the root frame."""
    # one (3, 3) @ (3, 2) product for both halves
    return (np.asarray(R, dtype=float) @ np.asarray(twist, dtype=float).reshape(2, 3).T).T.ravel()


def quat_rate(quat_wxyz: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """d(q)/dt (4,) of a unit quaternion wxyz under angular velocity ``omega`` (root frame)."""
    w, x, y, z = quat_wxyz
    ox, oy, oz = omega
    return 0.5 * np.array(
        [
            -x * ox - y * oy - z * oz,
            w * ox + y * oz - z * oy,
            w * oy - x * oz + z * ox,
            w * oz + x * oy - y * ox,
        ]
    )


def dls(J: np.ndarray, xdot: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares ``J^T (J J^T + damping^2 I)^-1 xdot``."""
    JJt = J @ J.T
    JJt.flat[:: JJt.shape[0] + 1] += damping * damping  # the diagonal
    return J.T @ np.linalg.solve(JJt, xdot)


_WARM: list[bool] = []


def warm_kernel() -> None:
    """Compile (or load from numba's cache) the M kernel once per process."""
    if not _WARM:
        z5 = np.zeros(5)
        joint_increment_kernel(z5, z5, 0.0, 0.0, 0.0, np.eye(3), np.zeros((6, 7)), 0.01,
                               np.empty(7))
        pose = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        touch_increment_kernel(pose, pose, pose, True, np.empty(7))
        chain = np.zeros((3, 6, 3))  # one joint, the hand and the wrist frame
        chain[:, :3] = np.eye(3)
        chain[0, 4, 0] = 1.0
        touch_correction_kernel(np.zeros(1), z5, z5, np.zeros(4), pose, True, chain,
                                np.empty(7), np.empty(7))
        check_touch_kernel()  # a cached copy of an older kinematics kernel is recompiled
        _WARM.append(True)


class KinematicModel(Protocol):
    """What M needs from ``tpc_hw.robot.kinematics.ArmModel``."""

    def fk(self, q: np.ndarray) -> np.ndarray: ...

    def jacobian(self, q: np.ndarray) -> np.ndarray: ...

    def wrist_rotation(self, q: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class TouchpadMappingConfig:
    """Gains of M (per pixel, see the module docstring) and the correction solve."""

    k_v: float = ranged(1e-4, 0.0, 1.0, "translation per pixel, m/px")
    k_w: float = ranged(1e-3, 0.0, 1.0, "rotation per pixel, rad/px")
    k_v_hand: float = ranged(1e-3, 0.0, 1.0, "hand joints per pixel when hand_gain='k_v', rad/px")
    hand_gain: Literal["k_w", "k_v"] = field(
        default="k_w", metadata={"doc": "001 uses k_w for T4, 002 writes k_v"}
    )
    damping: float = ranged(0.01, 1e-6, 1.0, "DLS damping of the 5-joint solve")
    max_age_s: float = ranged(0.2, 1e-3, 10.0, "older touchpad samples are stale")
    min_pixels: float = ranged(0.0, 0.0, 1e4, "slides below this total |du|+|dv| are ignored")


class TouchpadCorrection:
    """:class:`~tpc_hw.control.sources.CorrectionSource` of the Ergonomic Touchpads (matrix M).

    Each call reads the touchpads once (``read_latest``: a stale or failed device raises, and
    the loop holds the arm), maps the slides to joint increments ``thetadot dt`` (wrist part by
    DLS on joints 0..4, hand part direct on joints 5, 6) and returns the pose increment
    ``delta_eps``:

    - ``relative=True`` (default): ``f(q + thetadot dt) - f(q)``, the motion the touch asks
      for, independent of how far the arm lags its moving target;
    - ``relative=False``: the papers' literal ``f(q + thetadot dt) - zhat`` with ``zhat`` the
      current target ``pose`` (regression + delta): after adding it the target is the pose the
      touch moves the arm to. The two agree once the arm has converged on its target (e.g.
      with the loop's ``pause_while_correcting``, 002 footnote 2); while the target moves, the
      literal form also folds the tracking lag into the accumulated correction.
    """

    technique = "touchpad_correction"

    @property
    def device(self) -> TouchpadArray:
        """The touchpads it reads (declared, see :mod:`tpc_hw.control.sources`)."""
        return self.touchpads

    def __init__(
        self,
        touchpads: TouchpadArray,
        model: KinematicModel,
        config: TouchpadMappingConfig | None = None,
        *,
        relative: bool = True,
    ) -> None:
        self.touchpads = touchpads
        self.model = model
        self.config = config or TouchpadMappingConfig()
        self.relative = relative
        self._touching = False
        self.last_dq: np.ndarray = np.zeros(7)
        self.use_kernel = True
        """Compute a touching call with
        :func:`~tpc_hw.control.mapping_kernel.touch_correction_kernel` (compiled, when the model
        has a packed ``chain``, e.g. ``ArmModel``; else the joint increment by
        :func:`~tpc_hw.control.mapping_kernel.joint_increment_kernel`); False: the numpy
        reference (same result to rounding)."""
        chain = getattr(model, "chain", None)
        self._chain = np.ascontiguousarray(chain, dtype=float) if chain is not None else None
        self._nq = (self._chain.shape[0] - 2,) if self._chain is not None else ()
        self._gains = np.zeros(4)  # k_v, k_w, k_h, damping of _gains_of
        self._gains_of: TouchpadMappingConfig | None = None
        warm_kernel()  # compile (or load numba's cache) now, never inside a control cycle

    @property
    def touching(self) -> bool:
        return self._touching

    def joint_increment(
        self,
        q: np.ndarray,
        du: np.ndarray,
        dv: np.ndarray,
        kin: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """``thetadot dt`` (7,) rad for the slides ``du``, ``dv`` (5,) px at joints ``q``.

        ``kin``: the wrist rotation (3, 3) and hand Jacobian (6, 7) at ``q`` if the caller has
        them (one kinematics pass per correction instead of three)."""
        c = self.config
        R = self.model.wrist_rotation(q) if kin is None else kin[0]
        if self.use_kernel:
            # C order, as the warm-up compiled it (another layout would compile in the cycle)
            J = np.ascontiguousarray(self.model.jacobian(q) if kin is None else kin[1],
                                     dtype=float)
            u = np.asarray(du, dtype=float)
            v = np.asarray(dv, dtype=float)
            if J.shape == (6, 7) and u.shape == (5,) and v.shape == (5,):
                dq = np.empty(7)
                k_h = c.k_w if c.hand_gain == "k_w" else c.k_v_hand
                joint_increment_kernel(u, v, c.k_v, c.k_w, k_h,
                                       np.ascontiguousarray(R, dtype=float), J, c.damping, dq)
                return dq
        xdot = rotate_twist(R, wrist_twist(du, dv, c.k_v, c.k_w))
        dq = np.zeros(7)
        if np.any(xdot):
            J = np.asarray(self.model.jacobian(q) if kin is None else kin[1])[:, :5]
            dq[:5] = dls(J, xdot, c.damping)
        k_h = c.k_w if c.hand_gain == "k_w" else c.k_v_hand
        dq[5] = k_h * du[4]
        dq[6] = k_h * dv[4]
        return dq

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        frame = self.touchpads.read_latest(self.config.max_age_s)
        du = np.asarray(frame.du, dtype=float)
        dv = np.asarray(frame.dv, dtype=float)
        # plain-float checks on the 10 numbers (cheaper than five numpy reductions per cycle)
        contact = frame.contact
        if type(contact) is not np.ndarray or contact.ndim != 1:
            contact = np.ravel(contact)
        self._touching = any(contact.tolist())
        du_l = du.tolist()
        dv_l = dv.tolist()
        if not (any(du_l) or any(dv_l)):
            return None
        if not all(map(math.isfinite, du_l + dv_l)):
            du = np.where(np.isfinite(du), du, 0.0)
            dv = np.where(np.isfinite(dv), dv, 0.0)
            du_l, dv_l = du.tolist(), dv.tolist()
        # sum |du| + sum |dv| in order, as numpy sums 5 values
        if sum(map(abs, du_l)) + sum(map(abs, dv_l)) <= self.config.min_pixels:
            return None
        q = np.asarray(q, dtype=float)
        if (self._chain is not None and self.use_kernel and q.shape == self._nq
                and du.shape == (5,) and dv.shape == (5,)):
            if self._gains_of is not self.config:  # the config may be replaced
                c = self.config
                self._gains = np.array([c.k_v, c.k_w,
                                        c.k_w if c.hand_gain == "k_w" else c.k_v_hand, c.damping])
                self._gains_of = self.config
            # one compiled call: the pass at q, joint increment, f(q + dq), the increment; C
            # order throughout, as the warm-up compiled it (no compile inside a cycle)
            out = np.empty(7)
            dq = np.empty(7)
            touch_correction_kernel(
                np.ascontiguousarray(q), np.ascontiguousarray(du), np.ascontiguousarray(dv),
                self._gains, np.ascontiguousarray(pose, dtype=float), self.relative,
                self._chain, dq, out,
            )
            self.last_dq = dq
            return out
        touch_kin = getattr(self.model, "touch_kinematics", None)
        if touch_kin is not None:  # hand pose, wrist rotation and Jacobian from one pass
            here, R_w, J = touch_kin(q)
            dq = self.joint_increment(q, du, dv, (R_w, J))
        else:
            here = None
            dq = self.joint_increment(q, du, dv)
        self.last_dq = dq
        if self.use_kernel and here is not None:
            out = np.empty(7)
            moved = np.asarray(self.model.fk(q + dq), dtype=float)
            touch_increment_kernel(moved, here, np.asarray(pose, dtype=float), self.relative,
                                   out)
            return out
        moved = normalize_pose(self.model.fk(q + dq))
        target = np.asarray(pose, dtype=float)
        # the increment is added to the target: express it in the target's quaternion
        # hemisphere (q and -q are one rotation, but their increments have opposite signs)
        if self.relative:
            ref = align_quat(self.model.fk(q) if here is None else here, target)
        else:
            ref = target
        return align_quat(moved, ref) - align_quat(ref, ref)
