"""The robot's part of ``tpc-hw label``: a brief motion in a movement class direction, and back.

003 §3.1: "the robot moves for a short period of time in one of the movement class directions,
and the human teacher is then prompted to touch". The class direction in the root frame comes
from :func:`tpc_hw.control.mapping.skin_class_increment` (forearm frame -> root frame by the
forearm rotation); joint velocities by damped least squares on the hand Jacobian
(:func:`tpc_hw.control.mapping.dls`), streamed at ``rate_hz`` (well inside the arm watchdog),
for ``duration_s`` out and the same back, then the arm is stopped. Any device error stops the arm.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class ArmMover:
    """Moves an ACTIVE :class:`~tpc_hw.interfaces.ArmJoints` briefly along a skin class."""

    def __init__(self, arm: Any, model: Any, *, speed_m_s: float = 0.02,
                 speed_rad_s: float = 0.15, duration_s: float = 0.8, rate_hz: float = 50.0,
                 damping: float = 0.02) -> None:
        self.arm = arm
        self.model = model
        self.speed_m_s = speed_m_s
        self.speed_rad_s = speed_rad_s
        self.duration_s = duration_s
        self.period_ns = round(1e9 / rate_hz)
        self.damping = damping
        self.side = getattr(model, "side", "right")

    def _stream(self, twist: np.ndarray, sign: float) -> None:
        from tpc_hw.control.mapping import dls

        clock = self.arm.clock
        t = clock.now_ns()
        n = max(1, round(self.duration_s * 1e9 / self.period_ns))
        dq_max = np.asarray(self.arm.limits.dq_max) * 0.5
        for _ in range(n):
            q = np.asarray(self.arm.read().q, dtype=float)
            J = np.asarray(self.model.jacobian(q))
            dq = np.clip(dls(J, sign * twist, self.damping), -dq_max, dq_max)
            self.arm.send_velocity(dq)
            t += self.period_ns
            clock.sleep_until(t)

    def demonstrate(self, cls: int) -> None:
        """Out along class ``cls`` for ``duration_s``, back for as long, then stop (bounded)."""
        from tpc_hw.control.mapping import skin_class_increment

        q = np.asarray(self.arm.read().q, dtype=float)
        if not np.all(np.isfinite(q)):
            return
        R = self.model.forearm_rotation(q)
        twist = skin_class_increment(int(cls), R, self.speed_m_s, self.speed_rad_s, self.side)
        try:
            self._stream(twist, 1.0)
            self._stream(twist, -1.0)
        finally:
            self.arm.stop()
