"""The arm daemon's resume gate: after a stop, motion starts again only from the measured state.

A daemon *closes* the gate whenever the arm was stopped or its command stream interrupted:
on ``activate``, on a watchdog stop (the client froze, was paused, or its link stalled), on a
stop (command or RPC, i.e. a hold), after a refused command, and when the stream switches
between velocity and position. While closed, the client's command is a *target*, not a
setpoint: the gate plans a jerk-limited trajectory from the measured joint state (``q``, ``dq``
from the newest sample; zero acceleration) to that target with ruckig, under *resume limits*
(a fraction of the arm's ``dq_max``, ``ddq_max``, ``dddq_max``), and the daemon sends the
trajectory's setpoint to the device on every tick of its loop. Each new client command
re-plans from the gate's current state. When the trajectory has reached the target the gate
opens and commands pass through unchanged until the next stop.

* position target: the setpoint moves toward it at most at ``speed_scale * dq_max`` (a target
  that jumped while the client was frozen is approached, never jumped to); a target velocity
  estimated from the last two targets lets a moving target be caught up exactly;
* velocity target: the velocity ramps from the measured velocity (about zero after a stop) at
  most at ``accel_scale * ddq_max`` (ruckig's velocity interface).

The gate never extends motion: the daemon's watchdog still stops the arm ``watchdog_s`` after
the client's last command, and closes the gate again. Step times are capped (``max_dt_s``) so a
stalled daemon thread cannot make one step cross the whole ramp.

Why ruckig: it is the well-kept online trajectory generator for exactly this (time-optimal,
jerk-limited, from any current state, including one beyond the limits); only the bookkeeping
of when to plan is written here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from tpc_hw.samples import JointLimits

SPEED_SCALE = 0.2
"""Resume speed as a fraction of ``dq_max`` (elbow: 0.35 rad/s of 1.745)."""
ACCEL_SCALE = 0.5
JERK_SCALE = 0.5
MAX_DT_S = 0.02
OPEN_POS_TOL = 1e-3
"""A position gate opens when its setpoint is this close to the target (rad) and moves at
about the target's speed (``OPEN_VEL_TOL``); a stream whose target keeps moving is never
reached exactly by a plan that is re-made on every command."""
OPEN_VEL_TOL = 0.02


@dataclass(frozen=True)
class Setpoint:
    """What the daemon sends to the device now: ``kind`` velocity (rad/s) or position (rad)."""

    kind: str
    values: np.ndarray


class ResumeGate:
    """Per-arm gate; not thread-safe (the daemon calls it under its lock). Times in s."""

    def __init__(self, limits: JointLimits, *, speed_scale: float = SPEED_SCALE,
                 accel_scale: float = ACCEL_SCALE, jerk_scale: float = JERK_SCALE,
                 max_dt_s: float = MAX_DT_S) -> None:
        for name, x in (("speed_scale", speed_scale), ("accel_scale", accel_scale),
                        ("jerk_scale", jerk_scale)):
            if not 0.0 < x <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {x}")
        if not max_dt_s > 0:
            raise ValueError(f"max_dt_s must be > 0, got {max_dt_s}")
        self.limits = limits
        self.n = len(limits.names)
        self.v_max = np.asarray(limits.dq_max, dtype=float) * speed_scale
        self.a_max = np.asarray(limits.ddq_max, dtype=float) * accel_scale
        self.j_max = np.asarray(limits.dddq_max, dtype=float) * jerk_scale
        self.max_dt_s = float(max_dt_s)
        self._otg = Ruckig(self.n)
        self._traj = Trajectory(self.n)
        self.closed = True
        self.closes = 0
        self._kind = ""
        self._state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._target: np.ndarray | None = None
        self._target_v = np.zeros(self.n)
        self._prev_target: tuple[float, np.ndarray] | None = None
        self._t_traj = 0.0
        self._t_last = 0.0
        self._planned = False

    def close(self) -> None:
        """Engage: the next command starts from the measured state."""
        if not self.closed:
            self.closes += 1
        self.closed = True
        self._kind = ""
        self._state = None
        self._target = None
        self._prev_target = None
        self._planned = False

    def needs_measured(self, kind: str) -> bool:
        """Whether :meth:`command` of this kind will start from the measured state."""
        return self.closed and (self._state is None or kind != self._kind) or (
            not self.closed and kind != self._kind)

    def command(self, kind: str, target: np.ndarray, q: np.ndarray, dq: np.ndarray,
                now_s: float) -> Setpoint:
        """A client command (kind velocity/position) accepted now; the setpoint to send.

        ``q``, ``dq`` are the newest measured joint state (rad, rad/s)."""
        target = np.asarray(target, dtype=float)
        if not self.closed:
            if kind == self._kind:
                return Setpoint(kind, target)
            self.close()  # a mode switch re-starts from the measured state
        if self._state is None or kind != self._kind:
            self._kind = kind
            self._state = (np.asarray(q, dtype=float).copy(),
                           np.asarray(dq, dtype=float).copy(), np.zeros(self.n))
            self._t_last = now_s
        else:
            self._advance(now_s)
        target_v = np.zeros(self.n)
        if kind == "position" and self._prev_target is not None:
            dt = now_s - self._prev_target[0]
            if 1e-4 < dt < 0.5:
                target_v = np.clip((target - self._prev_target[1]) / dt,
                                   -0.99 * self.v_max, 0.99 * self.v_max)
        self._prev_target = (now_s, target.copy())
        self._target = target
        self._target_v = target_v
        self._plan(target_v)
        return self._setpoint()

    def tick(self, now_s: float) -> Setpoint | None:
        """The setpoint to send on this loop tick while the gate is closed with a target (None
        otherwise); opens the gate when the trajectory has reached the target."""
        if not self.closed or self._state is None or not self._planned:
            return None
        self._advance(now_s)
        sp = self._setpoint()
        if self._t_traj >= self._traj.duration or self._caught_up():
            assert self._target is not None
            self.closed = False
            self._planned = False
            if self._kind == "velocity":
                return Setpoint("velocity", self._target.copy())
        return sp

    # -- internals -------------------------------------------------------------------------------
    def _caught_up(self) -> bool:
        assert self._state is not None and self._target is not None
        p, v, _ = self._state
        if self._kind == "velocity":
            return bool(np.all(np.abs(v - self._target) <= 1e-3))
        return bool(np.all(np.abs(p - self._target) <= OPEN_POS_TOL)
                    and np.all(np.abs(v - self._target_v) <= OPEN_VEL_TOL))

    def _plan(self, target_v: np.ndarray) -> None:
        assert self._state is not None and self._target is not None
        p, v, a = self._state
        inp = InputParameter(self.n)
        inp.current_position = p.tolist()
        inp.current_velocity = v.tolist()
        inp.current_acceleration = a.tolist()
        inp.max_velocity = self.v_max.tolist()
        inp.max_acceleration = self.a_max.tolist()
        inp.max_jerk = self.j_max.tolist()
        if self._kind == "velocity":
            inp.control_interface = ControlInterface.Velocity
            inp.target_velocity = np.clip(self._target, -self.limits.dq_max,
                                          self.limits.dq_max).tolist()
            inp.target_acceleration = [0.0] * self.n
        else:
            inp.target_position = self._target.tolist()
            inp.target_velocity = target_v.tolist()
            inp.target_acceleration = [0.0] * self.n
        res = self._otg.calculate(inp, self._traj)
        if res not in (Result.Working, Result.Finished):
            raise ValueError(f"resume gate: ruckig could not plan ({res})")
        self._t_traj = 0.0
        self._planned = True

    def _advance(self, now_s: float) -> None:
        dt = min(max(0.0, now_s - self._t_last), self.max_dt_s)
        self._t_last = now_s
        if not self._planned or dt == 0.0:
            return
        self._t_traj = min(self._t_traj + dt, self._traj.duration)
        p, v, a = self._traj.at_time(self._t_traj)
        self._state = (np.asarray(p), np.asarray(v), np.asarray(a))

    def _setpoint(self) -> Setpoint:
        assert self._state is not None
        p, v, _ = self._state
        if self._kind == "velocity":
            return Setpoint("velocity", np.clip(v, -self.limits.dq_max, self.limits.dq_max))
        return Setpoint("position", np.clip(p, self.limits.q_min, self.limits.q_max))
