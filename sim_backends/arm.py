"""Simulated 7-DoF iCub arm (backend ``sim.arm``): velocity and position streams on a sim clock.

The joint-space model, per joint, with the real iCub limits (:mod:`tpc_hw.robot.limits`):

* first-order velocity tracking ``d(dq)/dt = (dq_ref - dq) / tau_s`` (the boards' velocity loop),
  integrated exactly over each substep (at most ``max_substep_s``);
* a position-direct stream (``send_position``) is followed by ``dq_ref = clip(kp (q_ref - q))``
  within the velocity limits;
* hard position limits: a joint reaching ``q_min``/``q_max`` stops there (never passes it); the
  coupled shoulder/elbow limits (:func:`tpc_hw.robot.limits.coupled_margins`) are not enforced
  here, as on the real boards: the IK keeps them;
* measurement: ``q`` quantised to ``encoder_resolution_rad`` after Gaussian noise ``noise_rad``;
  ``dq`` with noise ``noise_dq_rad_s``;
* command watchdog: no command within ``watchdog_s`` (default 0.1 s, the iCub boards'
  ``TIMEOUTS velocity`` and fakeMotionControl) -> zero velocity reference, counted in
  :attr:`SimArm.watchdog_trips`. Deactivate, close and any fault also zero the reference.

Commands follow :class:`tpc_hw.interfaces.ArmJoints`: LifecycleError unless ACTIVE (``stop`` is
allowed in any open state); then the one arm check (:func:`tpc_hw.kinds.arm.checked_command`:
wrong shape, not finite or beyond the limits -> the arm stops, LimitViolationError). Fault
knobs (``faults``) are those of :class:`~tpc_hw.sim_backends.base.SimDevice`.

Physics thread (``physics_thread = true``, monotonic clock only): the physics and the sampling
run on their own thread at ``rate_hz``, as a real arm's boards run beside the controller;
``read`` then returns the newest sample without computing, commands take effect at the next
physics step (at most one board period later), and the thread's CPU time is counted in
:attr:`SimArm.physics_cpu_ns` (its cost, kept apart from the loop's). With a simulated clock the
option is ignored: the physics stays lazy and deterministic.

The kinematics (pinocchio model built from the icub-models URDF) is available as
:attr:`SimArm.kinematics` for simulated sensors that need the hand or forearm pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.interfaces import State
from tpc_hw.kinds.arm import checked_command
from tpc_hw.robot.models import DEFAULT_MODEL, robot_model
from tpc_hw.samples import JointLimits, JointState, Stamp
from tpc_hw.sim_backends.arm_kernel import measure, substeps
from tpc_hw.sim_backends.base import FaultConfig, RealTimeSync, SimDevice, rt_stat

DEFAULT_Q0: tuple[float, ...] = tuple(
    math.radians(d) for d in (-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0)
)
"""Pre-reach posture (rad): upper arm forward and slightly abducted, elbow at 45 deg."""


@dataclass(frozen=True)
class SimArmConfig:
    """Parameters of a simulated arm (the ``[devices.NAME]`` table of a rig)."""

    side: Literal["right", "left"] = "right"
    model: str = field(
        default=DEFAULT_MODEL,
        metadata={"doc": "robot model (tpc_hw.robot.models): 'icub-v2.5' or an icub-models name"},
    )
    rate_hz: float = ranged(1000.0, 1.0, 10000.0, "state samples per second (board rate)")
    tau_s: float = ranged(0.02, 1e-4, 1.0, "velocity tracking time constant, s")
    position_gain: float = ranged(20.0, 0.1, 1000.0, "position-stream gain, 1/s")
    encoder_resolution_rad: float = ranged(2 * math.pi / 65536, 0.0, 0.1, "quantisation step, rad")
    noise_rad: float = ranged(5e-5, 0.0, 0.1, "position noise std, rad")
    noise_dq_rad_s: float = ranged(1e-3, 0.0, 1.0, "velocity noise std, rad/s")
    watchdog_s: float = ranged(0.1, 0.001, 10.0, "no command for this long -> zero velocity")
    max_substep_s: float = ranged(0.001, 1e-5, 0.1, "longest physics integration step, s")
    q0: tuple[float, ...] = DEFAULT_Q0
    physics_thread: bool = field(
        default=False,
        metadata={"doc": "physics on its own thread at rate_hz (monotonic clock only)"},
    )
    faults: FaultConfig = FaultConfig()

    def __post_init__(self) -> None:
        lim = robot_model(self.model).default_limits(self.side)
        if len(self.q0) != len(lim.names):
            n = len(lim.names)
            raise ValueError(f"q0 must have {n} joint angles (rad), got {len(self.q0)}")
        q0 = np.asarray(self.q0, dtype=float)
        if not np.all(np.isfinite(q0)) or np.any(q0 < lim.q_min) or np.any(q0 > lim.q_max):
            raise ValueError(f"q0 {self.q0} is outside the {self.side} arm's joint limits")


class SimArm(SimDevice[JointState]):
    """One simulated iCub arm implementing :class:`tpc_hw.interfaces.ArmJoints`."""

    protocol = "arm"
    config_class = SimArmConfig

    def __init__(
        self, config: Any = None, *, clock: Any = None, name: str = "", seed: int = 0
    ) -> None:
        super().__init__(config, clock=clock, name=name, seed=seed)
        cfg: SimArmConfig = self.config
        self._limits = robot_model(cfg.model).default_limits(cfg.side)
        self._names = self._limits.names
        self._q = np.asarray(cfg.q0, dtype=float).copy()
        self._dq = np.zeros(7)
        self._dq_ref = np.zeros(7)
        self._q_ref: np.ndarray | None = None  # position-stream target, None in velocity mode
        self._deadline_ns: int | None = None  # watchdog expiry of the current command stream
        self.watchdog_trips = 0
        self._kin: Any = None
        # hot-path constants (the 1 kHz loop calls read + command every period)
        self._tau = float(cfg.tau_s)
        self._dq_cap = self._limits.dq_max * (1 + 1e-9)
        self._a_dt = (-1.0, 0.0, 0.0)  # (dt, exp(-dt / tau), tau (1 - exp(-dt / tau)))
        self._kp = float(cfg.position_gain)
        self._max_sub = float(cfg.max_substep_s)
        self._noise_q, self._noise_dq = float(cfg.noise_rad), float(cfg.noise_dq_rad_s)
        self._res = float(cfg.encoder_resolution_rad)
        self._inv_res = 1.0 / self._res if self._res > 0 else 0.0
        self._ref_scratch = np.zeros(7)
        # writable contiguous copies of the limits: the kernel's one compiled signature
        self._q_lo = np.array(self._limits.q_min, dtype=float)
        self._q_hi = np.array(self._limits.q_max, dtype=float)
        self._dq_lim = np.array(self._limits.dq_max, dtype=float)
        self._noise = np.empty((0, 14))
        self._noise_i = 0
        self._physics_rt = RealTimeSync(self, "physics", "sim_arm")  # also self._rt

    # -- ArmJoints properties -------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def limits(self) -> JointLimits:
        return self._limits

    @property
    def model_name(self) -> str:
        """The robot model of this arm (:func:`tpc_hw.robot.models.robot_model`)."""
        return str(self.config.model)

    @property
    def watchdog_s(self) -> float:
        return float(self.config.watchdog_s)

    @property
    def commanded_velocity(self) -> np.ndarray:
        """The velocity reference in force now (rad/s, (7,)); zeros after stop or watchdog."""
        with self._lock:
            if self._q_ref is not None:
                return self._position_ref_velocity()
            return self._dq_ref.copy()

    @property
    def true_q(self) -> np.ndarray:
        """Ground-truth joint positions (rad) now (simulation only; no noise, no quantisation)."""
        with self._lock:
            if self.state is not State.CLOSED:
                self.sync()
            return self._q.copy()

    @property
    def kinematics(self) -> Any:
        """The arm's :class:`tpc_hw.robot.kinematics.ArmModel` (built on first use)."""
        if self._kin is None:
            from tpc_hw.robot.models import arm_model_for

            self._kin = arm_model_for(self)
        return self._kin

    # -- commands ---------------------------------------------------------------------------------
    def send_velocity(self, dq: np.ndarray) -> None:
        """Joint velocity reference (rad/s, (7,)), held until the next command or the watchdog."""
        with self._lock:
            self._require_active("send_velocity")
            self.sync()
            v = checked_command(self, "velocity", dq)
            self._q_ref = None
            self._dq_ref = v.copy()
            self._deadline_ns = self.clock.now_ns() + round(self.watchdog_s * 1e9)

    def send_position(self, q: np.ndarray) -> None:
        """Joint position reference (rad, (7,)) of a position-direct stream."""
        with self._lock:
            self._require_active("send_position")
            self.sync()
            t = checked_command(self, "position", q)
            self._q_ref = t.copy()
            self._deadline_ns = self.clock.now_ns() + round(self.watchdog_s * 1e9)

    def stop(self) -> None:
        """Zero velocity reference now (any open state)."""
        with self._lock:
            self._require_open("stop")
            self.sync()
            self._halt()

    def _halt(self) -> None:
        self._q_ref = None
        self._dq_ref = np.zeros(7)
        self._deadline_ns = None

    # -- physics thread ---------------------------------------------------------------------------
    _physics = rt_stat("thread", "The physics thread (monotonic clock), None when not running.")
    physics_cpu_ns = rt_stat("cpu_ns", "CPU time spent by the physics thread (ns); 0 without one.")
    physics_steps = rt_stat("steps", "Physics steps the physics thread ran.")

    # -- lifecycle hooks --------------------------------------------------------------------------
    def _on_sim_open(self, t_ns: int) -> None:
        self._q = np.asarray(self.config.q0, dtype=float).copy()
        self._dq = np.zeros(7)
        self._halt()
        self._physics_rt.stop()
        self._physics_rt.start(self.config.physics_thread)

    def _on_activate(self) -> None:
        self.sync()
        self._halt()

    def _on_deactivate(self) -> None:
        self._halt()

    def _on_close(self) -> None:
        self._halt()
        self._physics_rt.stop()

    # -- physics ---------------------------------------------------------------------------------
    def _position_ref_velocity(self) -> np.ndarray:
        assert self._q_ref is not None
        v = self.config.position_gain * (self._q_ref - self._q)
        return np.clip(v, -self._limits.dq_max, self._limits.dq_max)

    def _integrate(self, dt: float, n: int = 1) -> None:
        """Exact first-order tracking over ``n`` substeps of ``dt`` s, each followed by the hard
        position limits (:func:`tpc_hw.sim_backends.arm_kernel.substeps`, in place)."""
        if self._a_dt[0] != dt:
            a = math.exp(-dt / self._tau)
            self._a_dt = (dt, a, self._tau * (1.0 - a))
        _, a, gain = self._a_dt
        position = self._q_ref is not None
        if position:
            # the kernel writes the reference of each substep here, never into _dq_ref
            ref, q_ref = self._ref_scratch, self._q_ref
        else:
            ref, q_ref = self._dq_ref, self._q
        substeps(self._q, self._dq, ref, q_ref, position, self._kp, self._dq_lim, self._q_lo,
                 self._q_hi, dt, a, gain, n)

    def _advance(self, t_ns: int) -> None:
        t0 = self._sim_ns
        if self._deadline_ns is not None and self._deadline_ns <= t_ns:
            self._run(t0, max(t0, self._deadline_ns))
            t0 = max(t0, self._deadline_ns)
            self._halt()
            self.watchdog_trips += 1
        self._run(t0, t_ns)

    def _run(self, t0_ns: int, t1_ns: int) -> None:
        span = (t1_ns - t0_ns) * 1e-9
        if span <= 0:
            return
        if self._q_ref is None:
            if not self._dq_ref.any() and not self._dq.any():
                return  # at rest, nothing to integrate (a long idle costs nothing)
            # constant velocity reference: the exponential solution is exact over any span, the
            # substeps only resolve when a joint meets its limit; after 10 tau the transient is
            # over and the rest of a long span is one step
            settle = 10.0 * self._tau
            if span > settle + self._max_sub:
                self._run_substeps(settle)
                self._integrate(span - settle)
                if np.all(np.abs(self._dq) < 1e-12):
                    self._dq[:] = 0.0
                return
        self._run_substeps(span)

    def _run_substeps(self, span: float) -> None:
        n = max(1, math.ceil(span / self._max_sub - 1e-9))
        self._integrate(span / n, n)

    # -- samples ---------------------------------------------------------------------------------
    def _next_noise(self) -> np.ndarray:
        """(14,) standard-normal draws: 7 for q, 7 for dq (drawn in blocks, same stream)."""
        i = self._next_noise_row()  # may draw a new block: index after it
        return self._noise[i]

    def _next_noise_row(self) -> int:
        """The row of ``self._noise`` holding the next 14 draws (a new block when used up)."""
        if self._noise_i >= len(self._noise):
            self._noise = self.rng.standard_normal((256, 14))
            self._noise_i = 0
        self._noise_i += 1
        return self._noise_i - 1

    def _capture(self, stamp: Stamp) -> JointState:
        i = self._next_noise_row()
        q, dq = np.empty(7), np.empty(7)
        measure(self._q, self._dq, self._noise, i, self._noise_q, self._noise_dq, self._res,
                self._inv_res, q, dq)
        return JointState(stamp, q, dq, self._names)
