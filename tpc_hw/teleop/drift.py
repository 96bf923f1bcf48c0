"""Differential heading drift of the arm IMUs, observed from the joint constraints.

Each IMU's heading (yaw about the vertical) drifts on its own when the magnetic field is
disturbed (xsens_xbus.md §7.2 step 1). A heading error common to all three sensors leaves the
elbow and wrist angles untouched but turns the shoulder; it cannot be seen without a trunk IMU
(the limit of three sensors: redo :meth:`NPoseCalibration.realign_heading` in a known pose).
The *differences* between neighbouring sensors can be seen, because the elbow and the wrist
have two degrees of freedom each:

* elbow (``R_el = Rz(flexion) Ry(pronation)``): the upper arm's flexion axis ``z_UA`` stays
  perpendicular to the forearm's long axis ``y_FA``, residual ``r_el = z_UA . y_FA``;
* wrist (``R_wr = Rx(flexion) Rz(deviation)``): the forearm's flexion axis ``x_FA`` stays
  perpendicular to the hand's deviation axis ``z_H``, residual ``r_wr = x_FA . z_H``.

A yaw error ``d`` of the distal sensor's world changes the residual by ``dr/dd =
u . (e_z x w)``; :class:`HeadingDriftObserver` takes one damped Gauss-Newton step per sample
on the forearm and hand world yaws (relative to the upper arm), so they follow slow drift while
the arm moves through poses where it is observable (forearm not vertical). With the forearm
hanging straight down the sensitivity is zero and the estimate simply holds. The observer
models drift *after* the calibration; sensor worlds that already disagree during the N-pose
(no heading reset) leave an error the world yaws alone cannot undo (tested). Written here
because it is specific to this three-IMU arm model; no library does it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from tpc_hw.teleop.human_arm import (
    NPoseCalibration,
    arm_kernel,
    quat_to_matrices,
    rot_x,
    rot_z,
)

_EZ = np.array([0.0, 0.0, 1.0])


@dataclass
class HeadingDriftObserver:
    """Tracks the forearm and hand IMU heading relative to the upper-arm IMU.

    ``calibration``: the N-pose calibration to correct (its ``world_yaw`` is updated);
    ``gain``: fraction of the Gauss-Newton step taken per sample (0..1);
    ``min_sensitivity``: damping of the step where the drift is barely observable;
    ``max_step_rad``: bound on the yaw change per sample (rad).
    :attr:`world_yaw` is always current; the ``calibration`` field is refreshed by
    :meth:`update` (not by the per-sample fast path :meth:`angles`).
    """

    calibration: NPoseCalibration
    gain: float = 0.02
    min_sensitivity: float = 0.3
    max_step_rad: float = 0.002
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False)
    """Newest (elbow, wrist) residuals, before the update (dimensionless, cos of an angle)."""

    def __post_init__(self) -> None:
        if not (0.0 < self.gain <= 1.0):
            raise ValueError(f"gain must be in (0, 1], got {self.gain}")
        self._yaw = np.asarray(self.calibration.world_yaw, dtype=float).copy()
        self._r_s_seg = np.ascontiguousarray(self.calibration.sensor_to_segment.as_matrix())
        self._r_tg = np.ascontiguousarray(
            (rot_z(self.calibration.heading_rad) @ rot_x(np.pi / 2)).T)

    @property
    def world_yaw(self) -> np.ndarray:
        """Current yaw corrections (rad) of the three sensors' worlds."""
        return self._yaw.copy()

    def update(self, quats_wxyz: np.ndarray) -> NPoseCalibration:
        """Take one IMU reading (3, 4) wxyz; return the corrected calibration."""
        self._step(quats_wxyz)
        self.calibration = replace(self.calibration, world_yaw=self._yaw.copy())
        return self.calibration

    def angles(self, quats_wxyz: np.ndarray) -> np.ndarray:
        """Update with the reading, then the human arm angles (7,) rad from it (the same as
        ``update(q).angles(q)``, without building a new calibration per sample)."""
        seg = self._step(quats_wxyz)
        kern = arm_kernel()
        if kern is None:
            return self.calibration.arm.angles_from_matrices(self._r_tg @ seg)
        trunk = np.empty((3, 3, 3))
        for i in range(3):
            kern.mat_mul(self._r_tg, seg[i], trunk[i], kern.FUSED)
        out = np.empty(7)
        kern.angles_from_matrices_into(trunk, self.calibration.arm.s, out, kern.FUSED)
        return out

    def _step(self, quats_wxyz: np.ndarray) -> np.ndarray:
        """One observer step; returns the corrected segment orientations (3, 3, 3) in G.
        A compiled kernel (:func:`tpc_hw.teleop.arm_kernel.drift_step`, the bits of the
        numpy lines below) where it can run."""
        q = np.array(quats_wxyz, dtype=float)  # a private, writable, contiguous copy
        kern = arm_kernel()
        if kern is not None and q.shape == (3, 4):
            seg = np.empty((3, 3, 3))
            if kern.drift_step(q, self._r_s_seg, self._yaw, float(self.gain),
                               float(self.min_sensitivity) ** 2, float(self.max_step_rad),
                               self.residuals, seg, kern.FUSED) == kern.OK:
                return seg
        if q.shape != (3, 4) or not np.all(np.isfinite(q)):
            raise ValueError(f"expected 3 finite quaternions wxyz (3, 4), got {q!r}")
        r_g_seg = quat_to_matrices(q) @ self._r_s_seg
        seg = np.stack([rot_z(self._yaw[i]) @ r_g_seg[i] for i in range(3)])
        # (proximal sensor, distal sensor, proximal axis, distal axis)
        for k, (p, d, ax_p, ax_d) in enumerate(((0, 1, 2, 1), (1, 2, 0, 2))):
            u = seg[p][:, ax_p]
            w = seg[d][:, ax_d]
            r = float(u @ w)
            g = float(u @ np.cross(_EZ, w))
            self.residuals[k] = r
            step = -self.gain * r * g / (g * g + self.min_sensitivity**2)
            step = float(np.clip(step, -self.max_step_rad, self.max_step_rad))
            # the distal sensor and everything after it turn together
            for j in range(d, 3):
                self._yaw[j] += step
                seg[j] = rot_z(step) @ seg[j]
        return seg
