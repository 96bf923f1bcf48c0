"""``tpc-hw calibrate xsens``: N-pose sensor-to-segment alignment of the three arm IMUs.

The teacher stands in the N-pose (arm hanging, palm facing the thigh) for ``duration_s``; the
orientations of the three IMUs are averaged (``scipy.spatial.transform.Rotation.mean``, the
chordal L2 mean) and handed to :class:`tpc_hw.teleop.human_arm.NPoseCalibration` (the model of
the teleoperation engineer), which gives each sensor-to-segment rotation and the body heading.
The check: the human joint angles computed from the same readings must be ~0 in the N-pose.
Stored as ``tpc-hw.xsens-npose`` (``.npz``): sensor_to_segment quaternions (3, 4) wxyz,
heading (rad), the residual angles (rad).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tpc_hw.errors import DeviceTimeoutError
from tpc_hw.store import save_arrays

FORMAT = "tpc-hw.xsens-npose"
VERSION = 1


@dataclass
class XsensCalibration:
    sensor_to_segment_wxyz: np.ndarray
    heading_rad: float
    residual_rad: np.ndarray
    n_frames: int
    spread_rad: float
    """Largest angle of a reading from its sensor's mean (did the teacher hold still?)."""

    def save(self, path: str | Path) -> None:
        save_arrays(path, FORMAT, VERSION, {
            "sensor_to_segment_wxyz": self.sensor_to_segment_wxyz,
            "residual_rad": self.residual_rad}, {
            "heading_rad": self.heading_rad, "n_frames": self.n_frames,
            "spread_rad": self.spread_rad})

    def describe(self) -> str:
        return (f"{self.n_frames} frames, heading {np.degrees(self.heading_rad):.1f} deg, "
                f"hold spread {np.degrees(self.spread_rad):.2f} deg, N-pose residual "
                f"max {np.degrees(np.abs(self.residual_rad).max()):.2f} deg")


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[..., [1, 2, 3, 0]]


def calibrate(imu: object, duration_s: float = 2.0, side: str = "right") -> XsensCalibration:
    """Average ``duration_s`` of N-pose readings and compute the alignment (bounded loop)."""
    from tpc_hw.teleop.human_arm import NPoseCalibration

    clock = imu.clock  # type: ignore[attr-defined]
    t_end = clock.now_ns() + round(duration_s * 1e9)
    quats, last = [], None
    step = 5_000_000
    for _ in range(int(duration_s * 1e9 // step) + 2):
        f = imu.read()  # type: ignore[attr-defined]
        if f.stamp.ok and f.stamp.seq != last and np.all(np.isfinite(f.quat)):
            last = f.stamp.seq
            quats.append(np.asarray(f.quat, dtype=np.float64))
        if clock.now_ns() >= t_end:
            break
        clock.sleep_until(min(t_end, clock.now_ns() + step))
    if len(quats) < 3:
        raise DeviceTimeoutError(f"IMUs gave only {len(quats)} readings in {duration_s} s")
    Q = np.stack(quats)  # (n, 3, 4) wxyz
    mean = np.zeros((3, 4))
    spread = 0.0
    for s in range(3):
        rots = Rotation.from_quat(_wxyz_to_xyzw(Q[:, s]))
        m = rots.mean()
        spread = max(spread, float(np.max((m.inv() * rots).magnitude())))
        mean[s] = m.as_quat()[[3, 0, 1, 2]]
    cal = NPoseCalibration.from_npose(mean, side=side)
    residual = np.asarray(cal.angles(mean), dtype=np.float64)
    s2s = cal.sensor_to_segment.as_quat()[:, [3, 0, 1, 2]]
    return XsensCalibration(s2s, float(cal.heading_rad), residual, len(quats), spread)
