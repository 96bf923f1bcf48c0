"""``tpc-hw calibrate touchpads``: the gains k_v (m/px) and k_w (rad/px) of M from guided swipes.

The teacher is asked to swipe each wrist pad (T0..T3) ``n`` times along its full length, the way
they would to ask for a large correction. The pixels of each swipe (summed relative motion while
in contact) give the pad's full-swipe length; the gains are chosen so that a median full swipe
asks for ``full_swipe_m`` of translation or ``full_swipe_rad`` of rotation (001/002 leave the
gains to the experimenter; these defaults, 2 cm and 0.2 rad, match the step sizes of the skin).
With a simulated rig the sim teacher performs the swipes (``SimTouchpads.swipe``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tpc_hw.errors import DeviceTimeoutError


@dataclass
class TouchpadGains:
    k_v: float
    k_w: float
    swipe_px: np.ndarray
    """(pads, n) pixel length of every guided swipe."""

    def describe(self) -> str:
        med = np.median(self.swipe_px, axis=1)
        per = ", ".join(f"T{i} {m:.0f} px" for i, m in enumerate(med))
        return f"full swipe: {per}; k_v = {self.k_v:.3g} m/px, k_w = {self.k_w:.3g} rad/px"

    def toml(self) -> str:
        return f"[control.touchpads]\nk_v = {self.k_v:.6g}\nk_w = {self.k_w:.6g}\n"


def record_swipe(pads: object, pad: int, timeout_s: float = 5.0, quiet_s: float = 0.3) -> float:
    """Pixels of one swipe on ``pad``: sum of |du| + |dv| from first contact until ``quiet_s``
    without motion (bounded by ``timeout_s``)."""
    clock = pads.clock  # type: ignore[attr-defined]
    t0 = clock.now_ns()
    total, started, last_move = 0.0, False, t0
    step = 10_000_000
    for _ in range(int(timeout_s * 1e9 // step) + 1):
        clock.sleep_until(clock.now_ns() + step)
        f = pads.read()  # type: ignore[attr-defined]
        if not f.stamp.ok:
            continue
        moved = abs(float(np.nan_to_num(f.du[pad]))) + abs(float(np.nan_to_num(f.dv[pad])))
        now = clock.now_ns()
        if moved > 0:
            total += moved
            started, last_move = True, now
        elif started and now - last_move > quiet_s * 1e9:
            return total
    if not started:
        raise DeviceTimeoutError(f"no swipe on T{pad} within {timeout_s} s")
    return total


def calibrate(pads: object, prompt: Callable[[int, int], None], n: int = 3,
              full_swipe_m: float = 0.02, full_swipe_rad: float = 0.2) -> TouchpadGains:
    """Guided swipes on T0..T3 (``prompt(pad, k)`` tells the teacher, or makes the sim swipe)."""
    px = np.zeros((4, n))
    for pad in range(4):
        for k in range(n):
            prompt(pad, k)
            px[pad, k] = record_swipe(pads, pad)
    full = float(np.median(px))
    if full <= 0:
        raise ValueError("the guided swipes moved 0 pixels")
    return TouchpadGains(full_swipe_m / full, full_swipe_rad / full, px)


def sim_prompt(pads: object, seed: int = 0, length_px: float = 400.0) -> Callable[[int, int], None]:
    """A sim teacher for :func:`calibrate`: full-length swipes along u, speed and length varying."""
    rng = np.random.default_rng([seed, 0x7AD])

    def prompt(pad: int, k: int) -> None:
        length = length_px * rng.uniform(0.85, 1.15)
        dur = rng.uniform(0.3, 0.6)
        pads.swipe(pad, length / dur, rng.normal(0, 10.0), dur)  # type: ignore[attr-defined]

    return prompt
