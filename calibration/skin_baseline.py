"""``tpc-hw calibrate skin-baseline``: the untouched level, noise and health of every taxel.

Nobody may touch the skin while it runs. The device's own compensation is re-calibrated first
(``TactileSkin.calibrate_baseline``, skinManager's calibration), then ``duration_s`` of frames
are read on the device clock and summarised per taxel: mean raw level, noise (std), the touch
threshold in skinManager's form (95th percentile of ``255 - raw`` minus its mean, >= 1), and
the taxels that look stuck (no variation at all at 0 or 255) or are flagged not valid. The
result is stored as a versioned ``.npz`` (``tpc-hw.skin-baseline``), used to judge a patch
before a labelling session.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tpc_hw.errors import DeviceTimeoutError
from tpc_hw.store import load_arrays, save_arrays

FORMAT = "tpc-hw.skin-baseline"
VERSION = 1


@dataclass
class SkinBaseline:
    mean_raw: np.ndarray
    std_raw: np.ndarray
    threshold: np.ndarray
    stuck: np.ndarray
    invalid: np.ndarray
    n_frames: int

    def save(self, path: str | Path) -> None:
        save_arrays(path, FORMAT, VERSION, {
            "mean_raw": self.mean_raw, "std_raw": self.std_raw, "threshold": self.threshold,
            "stuck": self.stuck, "invalid": self.invalid}, {"n_frames": self.n_frames})

    @classmethod
    def load(cls, path: str | Path) -> SkinBaseline:
        meta, a = load_arrays(path, FORMAT, VERSION)
        return cls(a["mean_raw"], a["std_raw"], a["threshold"], a["stuck"], a["invalid"],
                   int(meta["n_frames"]))

    def describe(self) -> str:
        ok = ~(self.stuck | self.invalid)
        return (f"{self.n_frames} frames; {int(ok.sum())}/{len(ok)} taxels healthy, "
                f"{int(self.stuck.sum())} stuck, {int(self.invalid.sum())} flagged not valid; "
                f"rest level {np.median(self.mean_raw[ok]):.1f} raw, noise "
                f"{np.median(self.std_raw[ok]):.2f} counts (median)")


def measure(skin: object, duration_s: float = 2.0, recalibrate: bool = True) -> SkinBaseline:
    """Read ``duration_s`` of untouched frames (bounded) and summarise them per taxel."""
    if recalibrate:
        skin.calibrate_baseline(min(duration_s, 1.0))  # type: ignore[attr-defined]
    clock = skin.clock  # type: ignore[attr-defined]
    t_end = clock.now_ns() + round(duration_s * 1e9)
    frames, valid, last = [], [], None
    step = 10_000_000  # poll every 10 ms; a frame counts once (by seq)
    for _ in range(int(duration_s * 1e9 // step) + 2):
        f = skin.read()  # type: ignore[attr-defined]
        if f.stamp.ok and f.stamp.seq != last:
            last = f.stamp.seq
            frames.append(np.asarray(f.raw, dtype=np.float64))
            valid.append(np.asarray(f.valid, dtype=bool))
        if clock.now_ns() >= t_end:
            break
        clock.sleep_until(min(t_end, clock.now_ns() + step))
    if len(frames) < 3:
        raise DeviceTimeoutError(f"skin gave only {len(frames)} frames in {duration_s} s")
    X = np.stack(frames)
    x = 255.0 - X
    std = X.std(axis=0)
    thr = np.maximum(np.percentile(x, 95, axis=0) - x.mean(axis=0), 1.0)
    stuck = (std == 0) & ((X[0] == 0) | (X[0] == 255))
    invalid = ~np.all(np.stack(valid), axis=0)
    return SkinBaseline(X.mean(axis=0), std, thr, stuck, invalid, len(frames))
