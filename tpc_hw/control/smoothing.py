"""Jerk-limited joint motion with ruckig, updated every control cycle.

:class:`JointSmoother` wraps ``ruckig.Ruckig`` (online trajectory generation, Berscheid and
Kroeger 2021) for the 7 arm joints with the arm's real limits (velocity, acceleration, jerk from
:class:`~tpc_hw.samples.JointLimits`). Each cycle it takes a new target, either a joint velocity
(the IK output, ``ControlInterface.Velocity``) or a joint position (teleoperation,
``ControlInterface.Position``), and returns the next state of a trajectory whose velocity,
acceleration and jerk stay within the limits.

No jump: the internal state starts from the *measured* joint state (:meth:`reset`) on
activation and after every pause or hold, and is resynchronised (:meth:`resync`) when the safety
layer changed the command, so the trajectory always continues from what the arm really does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from tpc_hw.errors import TpcHwError
from tpc_hw.samples import JointLimits


@njit(cache=True, fastmath=False)
def clip_velocity_kernel(v: np.ndarray, v_max: np.ndarray, out: np.ndarray) -> bool:
    """``out = min(max(v, -v_max), v_max)`` per joint (rad/s) if every ``v`` is finite (else
    False, ``out`` not written): the per-cycle velocity target's check and clip in one call
    instead of a Python loop over the joints (~7 us at 1 kHz on the loop's machine)."""
    n = v.shape[0]
    for i in range(n):
        if not math.isfinite(v[i]):
            return False
    for i in range(n):
        out[i] = min(max(v[i], -v_max[i]), v_max[i])
    return True


_WARM: list[bool] = []


class SmoothingError(TpcHwError):
    """ruckig refused the input (e.g. a non-finite target or a limit of 0)."""


class JointSmoother:
    """ruckig for ``n`` joints at period ``dt_s`` with the limits of ``limits``.

    ``scale`` (0, 1] scales velocity, acceleration and jerk limits (a margin below the hardware
    limits, enforced again by the safety supervisor).
    """

    def __init__(self, limits: JointLimits, dt_s: float, *, scale: float = 1.0) -> None:
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"scale must be in (0, 1], got {scale}")
        if dt_s <= 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.limits = limits
        self.dt_s = float(dt_s)
        self.n = len(limits.dq_max)
        self._otg = Ruckig(self.n, self.dt_s)
        self._inp = InputParameter(self.n)
        self._out = OutputParameter(self.n)
        self.set_scale(scale)
        self._inp.target_acceleration = [0.0] * self.n
        self._interface = self._inp.control_interface
        self._initialised = False
        # the state as arrays, made from ruckig's lists only when read (None: not made yet)
        self._qa: np.ndarray | None = np.zeros(self.n)
        self._dqa: np.ndarray | None = np.zeros(self.n)
        self._ddqa: np.ndarray | None = np.zeros(self.n)
        self._vt = np.zeros(self.n)  # the clipped velocity target of this cycle
        self._shape = (self.n,)
        if not _WARM:  # compile (or load numba's cache) now, never inside a control cycle
            clip_velocity_kernel(np.zeros(self.n), self._vmax, self._vt)
            _WARM.append(True)

    @property
    def q(self) -> np.ndarray:
        """Joint positions (rad) of the current trajectory state."""
        if self._qa is None:
            self._qa = np.array(self._inp.current_position)
        return self._qa

    @property
    def dq(self) -> np.ndarray:
        """Joint velocities (rad/s) of the current trajectory state."""
        if self._dqa is None:
            self._dqa = np.array(self._inp.current_velocity)
        return self._dqa

    @property
    def ddq(self) -> np.ndarray:
        """Joint accelerations (rad/s^2) of the current trajectory state."""
        if self._ddqa is None:
            self._ddqa = np.array(self._inp.current_acceleration)
        return self._ddqa

    def set_scale(self, scale: float) -> None:
        """Scale the velocity, acceleration and jerk limits by ``scale`` in (0, 1]."""
        s = float(np.clip(scale, 1e-3, 1.0))
        self._vmax = np.asarray(self.limits.dq_max, float) * s
        self._amax = np.asarray(self.limits.ddq_max, float) * s
        self._vmax_l = self._vmax.tolist()
        self._inp.max_velocity = self._vmax_l
        self._inp.max_acceleration = self._amax.tolist()
        self._inp.max_jerk = (np.asarray(self.limits.dddq_max, float) * s).tolist()
        self.scale = s

    @property
    def initialised(self) -> bool:
        return self._initialised

    def reset(
        self, q: np.ndarray, dq: np.ndarray | None = None, ddq: np.ndarray | None = None
    ) -> None:
        """Start from the measured state ``q`` rad, ``dq`` rad/s (default 0), ``ddq`` rad/s^2."""
        q = np.asarray(q, dtype=float)
        dq = np.zeros(self.n) if dq is None else np.asarray(dq, dtype=float)
        ddq = np.zeros(self.n) if ddq is None else np.asarray(ddq, dtype=float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(ddq))):
            raise SmoothingError("reset with a non-finite joint state")
        # a measured velocity beyond the (scaled) limit would make ruckig refuse: clip it
        vmax, amax = self._vmax, self._amax
        self._qa, self._dqa = q.copy(), np.clip(dq, -vmax, vmax)
        self._ddqa = np.clip(ddq, -amax, amax)
        self._push_state()
        self._initialised = True

    def resync(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray | None = None) -> None:
        """Replace the internal state by the commanded one after the safety layer changed it."""
        self.reset(q, dq, self.ddq if ddq is None else ddq)

    def _push_state(self) -> None:
        self._inp.current_position = self.q.tolist()
        self._inp.current_velocity = self.dq.tolist()
        self._inp.current_acceleration = self.ddq.tolist()

    def _advance(self) -> None:
        if not self._initialised:
            raise SmoothingError("JointSmoother.reset(measured state) must be called first")
        res = self._otg.update(self._inp, self._out)
        if res not in (Result.Working, Result.Finished):
            raise SmoothingError(f"ruckig update failed: {res}")
        self._out.pass_to_input(self._inp)  # the new state is ruckig's current state now
        self._qa = self._dqa = self._ddqa = None

    def _step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._advance()
        return self.q, self.dq, self.ddq

    def step_velocity(self, dq_target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One cycle toward the joint velocity ``dq_target`` rad/s (clipped to the limits).

        Returns the next ``(q, dq, ddq)`` (rad, rad/s, rad/s^2).
        """
        self._velocity_target(dq_target)
        return self._step()

    def velocity_step(self, dq_target: np.ndarray) -> np.ndarray:
        """:meth:`step_velocity` returning only the next ``dq`` (rad/s): the control loop's
        step (``q`` and ``ddq`` are made only if read)."""
        self._velocity_target(dq_target)
        self._advance()
        return self.dq

    def velocity_step_clipped(self) -> np.ndarray:
        """:meth:`velocity_step` for a target already checked and clipped into ``_vt`` (the
        loop's fused IK kernel, :func:`~tpc_hw.control.cycle_kernel.ik_clip_kernel`, writes
        it with ``_vmax``): the same ruckig input and step."""
        self._velocity_input()
        self._advance()
        return self.dq

    def _velocity_target(self, dq_target: np.ndarray) -> None:
        """Check and clip the velocity target (rad/s) into ruckig's input; an array already
        float (n,) C-contiguous (the loop's) goes to the kernel as it is."""
        v = dq_target
        if type(v) is not np.ndarray or v.shape != self._shape or v.dtype != np.float64 or (
                not v.flags.c_contiguous):
            v = np.asarray(v, dtype=float)
            if v.shape != self._shape:  # e.g. one value for every joint
                v = np.broadcast_to(v, self._shape)
            v = np.ascontiguousarray(v)  # the layout the warm-up compiled
        if not clip_velocity_kernel(v, self._vmax, self._vt):
            raise SmoothingError("non-finite velocity target")
        self._velocity_input()

    def _velocity_input(self) -> None:
        """Ruckig's input in the velocity interface with the clipped target ``_vt``."""
        inp = self._inp
        if self._interface is not ControlInterface.Velocity:
            inp.control_interface = ControlInterface.Velocity
            self._interface = ControlInterface.Velocity
        inp.target_velocity = self._vt.tolist()  # a list: ruckig's cheapest input

    def step_position(
        self, q_target: np.ndarray, dq_target: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One cycle toward the joint position ``q_target`` rad (clipped to the position limits).

        ``dq_target``: velocity at the target (default 0). Returns the next ``(q, dq, ddq)``.
        """
        p = np.asarray(q_target, dtype=float)
        if not np.all(np.isfinite(p)):
            raise SmoothingError("non-finite position target")
        p = np.clip(p, self.limits.q_min, self.limits.q_max)
        vmax = self._vmax
        v = np.zeros(self.n) if dq_target is None else np.clip(dq_target, -vmax, vmax)
        self._inp.control_interface = ControlInterface.Position
        self._interface = ControlInterface.Position
        self._inp.target_position = p.tolist()
        self._inp.target_velocity = v.tolist()
        return self._step()
