"""``tpc-hw calibrate ft``: the offset of the upper-arm FT sensor, measured with the arm still.

Nobody may touch the arm, and the arm must not move (its device stays INACTIVE: it is never
commanded here). Steps, all on the device clock and bounded:

1. steadiness: ``check_s`` of readings; the spread (std) of every force axis must stay below
   ``max_std_force_n`` and of every torque axis below ``max_std_torque_nm`` (a touch, a
   vibration or a moving arm shows as spread), else :class:`CalibrationError`;
2. the sensor's own :meth:`~tpc_hw.kinds.force_torque.ForceTorque.calibrate_offset` over
   ``duration_s`` (the mean raw wrench becomes the offset that every later reading loses);
3. the arm (if given) must have moved less than ``max_motion_rad`` on every joint between the
   start and the end, else CalibrationError (then the device holds an offset measured while
   moving: calibrate again before using it).

The result (offset, spread, posture, frame) is stored as a versioned ``.npz``
(``tpc-hw.ft-offset``) for the record; the offset lives in the device, as skinManager's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tpc_hw.errors import DeviceTimeoutError
from tpc_hw.store import load_arrays, save_arrays

FORMAT = "tpc-hw.ft-offset"
VERSION = 1


class CalibrationError(ValueError):
    """The conditions of the measurement were not met (arm moved, wrench not steady)."""


@dataclass
class FtOffset:
    """``offset`` (6,) N, N·m subtracted by the device; ``std`` (6,) spread of the steadiness
    window; ``q`` (7,) rad the arm posture (NaN without an arm); ``frame`` the sensor frame."""

    offset: np.ndarray
    std: np.ndarray
    q: np.ndarray
    frame: str
    n_frames: int

    def save(self, path: str | Path) -> None:
        save_arrays(path, FORMAT, VERSION, {"offset": self.offset, "std": self.std, "q": self.q},
                    {"frame": self.frame, "n_frames": self.n_frames})

    @classmethod
    def load(cls, path: str | Path) -> FtOffset:
        meta, a = load_arrays(path, FORMAT, VERSION)
        return cls(a["offset"], a["std"], a["q"], str(meta["frame"]), int(meta["n_frames"]))

    def describe(self) -> str:
        f, t = self.offset[:3], self.offset[3:]
        return (f"frame {self.frame}: offset F = [{f[0]:.3f}, {f[1]:.3f}, {f[2]:.3f}] N, "
                f"T = [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}] N.m; spread "
                f"{self.std[:3].max():.3f} N, {self.std[3:].max():.4f} N.m over "
                f"{self.n_frames} frames")


def _arm_q(arm: Any) -> np.ndarray:
    if arm is None:
        return np.full(7, np.nan)
    return np.asarray(arm.read().q, dtype=float)


def measure(ft: Any, duration_s: float = 2.0, *, arm: Any = None, check_s: float = 0.5,
            max_std_force_n: float = 0.5, max_std_torque_nm: float = 0.05,
            max_motion_rad: float = 0.005) -> FtOffset:
    """Steadiness check, then the device's offset calibration (module docstring)."""
    if not (0 < check_s <= 60):
        raise ValueError(f"check_s must be in (0, 60] s, got {check_s}")
    clock = ft.clock
    q0 = _arm_q(arm)
    period_ns = 5_000_000
    t_end = clock.now_ns() + round(check_s * 1e9)
    frames: list[np.ndarray] = []
    last_seq = None
    for _ in range(int(check_s * 1e9 // period_ns) + 2):  # bounded
        s = ft.read()
        if s.stamp.ok and s.stamp.seq != last_seq:
            frames.append(np.concatenate([s.force, s.torque]))
            last_seq = s.stamp.seq
        now = clock.now_ns()
        if now >= t_end:
            break
        clock.sleep_until(min(t_end, now + period_ns))
    if len(frames) < 2:
        raise DeviceTimeoutError(f"ft offset: {len(frames)} OK readings in {check_s} s "
                                 "(is the sensor publishing?)")
    std = np.std(np.array(frames), axis=0)
    if std[:3].max() > max_std_force_n or std[3:].max() > max_std_torque_nm:
        raise CalibrationError(
            f"ft offset: the wrench is not steady (spread {std[:3].max():.3f} N > "
            f"{max_std_force_n} N or {std[3:].max():.4f} N.m > {max_std_torque_nm} N.m): "
            "keep the arm still and untouched")
    offset = np.asarray(ft.calibrate_offset(duration_s), dtype=float)
    q1 = _arm_q(arm)
    moved = np.abs(q1 - q0)
    if arm is not None and not np.all(np.isfinite(moved)):
        raise CalibrationError("ft offset: the arm's joint state is unknown (no OK reading), "
                               "so its stillness cannot be checked")
    if arm is not None and moved.max() > max_motion_rad:
        raise CalibrationError(
            f"ft offset: the arm moved {np.nanmax(moved):.4f} rad during the measurement "
            f"(max {max_motion_rad} rad); the device's offset is suspect: calibrate again")
    return FtOffset(offset, std, q1, str(ft.frame), len(frames))
