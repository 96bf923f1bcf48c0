"""The safety supervisor between the smoother and the arm.

Every command the loops send passes :meth:`SafetySupervisor.limit`, which enforces, in order:

1. hold / e-stop: zero velocity while a device is stale or failed (:meth:`hold`, with the
   reason) or after :meth:`estop` (callable from any thread; it also calls the arm's ``stop``);
2. acceleration and jerk limits relative to the previous command (speeding up only: braking
   harder than the limits is always allowed, stopping wins over smoothness);
3. joint velocity limits;
4. joint position limits: the speed toward a limit is capped to what the acceleration limit can
   still stop before ``q_limit -/+ margin`` (``v <= sqrt(2 a d)`` and ``v <= d / dt``);
5. the Cartesian hand-speed cap: while the teacher touches the robot the hand's linear speed
   ``|J_v dq|`` is at most ``contact_speed_m_s`` (default 0.25 m/s, the reduced speed of ISO
   10218-1 for collaborative operation), otherwise at most ``max_hand_speed_m_s``.

:meth:`clamp_correction` bounds the size of one touch correction ``delta_eps`` (position norm
and quaternion-part norm). Every intervention is counted by name in :attr:`counts`.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tpc_hw.config import ranged
from tpc_hw.control.safety_kernel import (
    ACCELERATION,
    HAND_SPEED,
    JERK,
    NON_FINITE,
    POSITION,
    VELOCITY,
    limit_packed_kernel,
)
from tpc_hw.errors import DeviceError
from tpc_hw.samples import JointLimits


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety supervisor (the ``[control.safety]`` table of a rig)."""

    contact_speed_m_s: float = ranged(0.25, 0.0, 2.0, "hand speed cap while touched, m/s")
    max_hand_speed_m_s: float = ranged(1.0, 0.0, 5.0, "hand speed cap otherwise, m/s")
    max_correction_m: float = ranged(0.02, 0.0, 1.0, "max position part of one delta_eps, m")
    max_correction_quat: float = ranged(0.05, 0.0, 2.0, "max |quaternion part| of one delta_eps")
    position_margin_rad: float = ranged(0.02, 0.0, 0.5, "keep this far inside the joint limits")
    limit_scale: float = ranged(1.0, 0.01, 1.0, "fraction of the joint vel/acc/jerk limits used")
    tolerance: float = ranged(1e-6, 0.0, 1.0, "relative slack before a limit counts as hit")


@dataclass
class SafeCommand:
    """The command after the supervisor: ``dq`` rad/s (7,), ``ddq`` rad/s^2, what limited it."""

    dq: np.ndarray
    ddq: np.ndarray
    limited: tuple[str, ...] = ()

    @property
    def changed(self) -> bool:
        return bool(self.limited)


_WARM: list[bool] = []


@dataclass
class HoldEvent:
    """One hold of the arm: when (clock ns), why, and when it was released (None: still held)."""

    t_ns: int
    reason: str
    released_ns: int | None = None


class SafetySupervisor:
    """Limits, contact speed cap, correction clamp, device hold and a thread-safe e-stop."""

    def __init__(
        self,
        limits: JointLimits,
        dt_s: float,
        config: SafetyConfig | None = None,
        *,
        stop: Callable[[], None] | None = None,
    ) -> None:
        self.limits = limits
        self.dt_s = float(dt_s)
        self.config = config or SafetyConfig()
        self._stop = stop
        s = self.config.limit_scale
        self.dq_max = np.asarray(limits.dq_max, float) * s
        self.ddq_max = np.asarray(limits.ddq_max, float) * s
        self.dddq_max = np.asarray(limits.dddq_max, float) * s
        m = self.config.position_margin_rad
        self.q_lo = np.asarray(limits.q_min, float) + m
        self.q_hi = np.asarray(limits.q_max, float) - m
        # constants of limit(), precomputed: it runs every control cycle
        tol = self.config.tolerance
        self._tol = 1.0 + tol
        self._j_dt = self.dddq_max * self.dt_s
        self._acc_tol_l = (tol * np.maximum(self.ddq_max, 1.0)).tolist()
        self._a_l = self.ddq_max.tolist()
        self._v_l = self.dq_max.tolist()
        self._jdt_l = self._j_dt.tolist()
        self._qlo_l = self.q_lo.tolist()
        self._qhi_l = self.q_hi.tolist()
        self._acc_tol = np.array(self._acc_tol_l)
        # the kernel's constants in one array (one argument to unbox per cycle)
        self._lim = np.ascontiguousarray(
            np.stack([self.ddq_max, self._j_dt, self.dq_max, self._acc_tol, self.q_lo, self.q_hi])
        )
        self._no_jac = np.zeros((3, len(self.dq_max)))
        self.use_kernel = True
        """Run :func:`~tpc_hw.control.safety_kernel.limit_kernel` in :meth:`limit` (compiled);
        False: the Python reference only (same result to rounding)."""
        if not _WARM:  # compile (or load numba's cache) now, never inside a control cycle
            z = np.zeros(len(self.dq_max))
            self._limit_kernel(z, z, z, z, False, np.zeros((3, len(z))))
            _WARM.append(True)
        self._lock = threading.Lock()
        self._estop = threading.Event()
        self._estop_reason = ""
        self.hold_reason: str | None = None
        self.hold_since_ns: int | None = None
        self.holds: list[HoldEvent] = []
        self.counts: Counter[str] = Counter()

    # -- e-stop and hold -------------------------------------------------------------------------
    def estop(self, reason: str = "e-stop") -> None:
        """Stop the arm now and refuse motion until :meth:`clear_estop`. Any thread."""
        with self._lock:
            self._estop_reason = reason
            self._estop.set()
        if self._stop is not None:
            # a failing stop keeps the e-stop set: the loop's own zero command follows
            with contextlib.suppress(DeviceError):
                self._stop()

    def clear_estop(self) -> None:
        with self._lock:
            self._estop.clear()
            self._estop_reason = ""

    @property
    def estopped(self) -> bool:
        return self._estop.is_set()

    @property
    def estop_reason(self) -> str:
        with self._lock:
            return self._estop_reason

    def hold(self, reason: str, t_ns: int = 0, *, restart: bool = False) -> None:
        """Hold the arm still because of ``reason`` (e.g. a stale device): zero velocity now
        (the ``stop`` callback), and :meth:`held_s` counts from the first cycle of the hold
        (or from now with ``restart``: the caller's hold changed kind, e.g. pause -> fault)."""
        if self.hold_reason is None or restart:
            self.hold_since_ns = t_ns
        if self._stop is not None:
            with contextlib.suppress(DeviceError):
                self._stop()
        if self.hold_reason != reason:
            if self.hold_reason is not None and self.holds:
                self.holds[-1].released_ns = t_ns
            self.holds.append(HoldEvent(t_ns, reason))
            self.counts["hold"] += 1
        self.hold_reason = reason

    def release(self, t_ns: int = 0) -> bool:
        """End a hold; True if there was one (the caller then resets its smoother)."""
        if self.hold_reason is None:
            return False
        self.hold_reason = None
        self.hold_since_ns = None
        if self.holds:
            self.holds[-1].released_ns = t_ns
        return True

    def held_s(self, t_ns: int) -> float:
        """How long (s) the current hold has lasted at ``t_ns``; 0 when not holding."""
        return 0.0 if self.hold_since_ns is None else (t_ns - self.hold_since_ns) * 1e-9

    @property
    def holding(self) -> bool:
        return self.hold_reason is not None or self.estopped

    # -- commands ----------------------------------------------------------------------------------
    def limit(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        dq_prev: np.ndarray,
        ddq_prev: np.ndarray,
        *,
        touching: bool = False,
        jacobian_v: np.ndarray | None = None,
    ) -> SafeCommand:
        """The safe joint velocity (7,) rad/s for the wanted ``dq`` at measured ``q``.

        ``dq_prev``/``ddq_prev``: the previous safe command and its acceleration.
        ``jacobian_v``: (3, 7) linear part of the hand Jacobian at ``q`` (root frame); without
        it the hand-speed cap is not applied.
        """
        dt = self.dt_s
        n = len(self.dq_max)
        if self.holding:
            self.counts["estop" if self.estopped else "hold_cycle"] += 1
            return SafeCommand(
                np.zeros(n), (np.zeros(n) - dq_prev) / dt, ("estop" if self.estopped else "hold",)
            )
        dq = np.asarray(dq, dtype=float)
        if self.use_kernel and dq.shape == (n,):  # the kernel checks for NaN and inf itself
            cmd = self._limit_kernel(q, dq, dq_prev, ddq_prev, touching, jacobian_v)
            if cmd is not None:
                return cmd
        elif np.isfinite(dq).all():
            return self._limit_reference(q, dq, dq_prev, ddq_prev, touching, jacobian_v)
        self.counts["non_finite"] += 1
        return SafeCommand(np.zeros(n), (np.zeros(n) - dq_prev) / dt, ("non_finite",))

    def limit_loop(self, q: np.ndarray, dq: np.ndarray, dq_prev: np.ndarray,
                   ddq_prev: np.ndarray, touching: bool, jacobian_v: np.ndarray) -> SafeCommand:
        """:meth:`limit` for the control loop's own buffers: float64 C-order ``q``, ``dq``,
        ``dq_prev``, ``ddq_prev`` (n,) and ``jacobian_v`` (3, n), passed to the kernel as they
        are (no conversions: ~5 us of the 8 us of :meth:`limit` on the loop's machine). A
        command that nothing limited is returned from here; every other case (holding, a limit
        hit, a non-finite ``dq``, the reference path) is :meth:`limit`'s, which counts it (the
        kernel is a pure function: it gives the same result again)."""
        if self.use_kernel and self.hold_reason is None and not self._estop.is_set():
            res = np.empty((2, q.shape[0]))
            c = self.config
            if not limit_packed_kernel(q, dq, dq_prev, ddq_prev, self._lim, self.dt_s,
                                       self._tol, jacobian_v, True,
                                       float(c.contact_speed_m_s if touching
                                             else c.max_hand_speed_m_s), res):
                return SafeCommand(res[0], res[1])
        return self.limit(q, dq, dq_prev, ddq_prev, touching=touching, jacobian_v=jacobian_v)

    def _limit_kernel(self, q: np.ndarray, dq: np.ndarray, dq_prev: np.ndarray,
                      ddq_prev: np.ndarray, touching: bool,
                      jacobian_v: np.ndarray | None) -> SafeCommand | None:
        """:meth:`limit` by :func:`limit_kernel`; None if ``dq`` is not finite."""
        res = np.empty((2, len(self.dq_max)))
        cap = self.config.contact_speed_m_s if touching else self.config.max_hand_speed_m_s
        flags = limit_packed_kernel(
            np.asarray(q, dtype=float), dq, np.asarray(dq_prev, dtype=float),
            np.asarray(ddq_prev, dtype=float), self._lim, self.dt_s, self._tol,
            self._no_jac if jacobian_v is None else np.asarray(jacobian_v, dtype=float),
            jacobian_v is not None, float(cap), res,
        )
        out = res[0]
        ddq = res[1]
        if not flags:
            return SafeCommand(out, ddq, ())
        if flags & NON_FINITE:
            return None
        limited: list[str] = []
        if flags & ACCELERATION:
            limited.append("acceleration")
        elif flags & JERK:
            limited.append("jerk")
        if flags & VELOCITY:
            limited.append("velocity")
        if flags & POSITION:
            limited.append("position")
        if flags & HAND_SPEED:
            limited.append("contact_speed" if touching else "hand_speed")
        for name in limited:
            self.counts[name] += 1
        return SafeCommand(out, ddq, tuple(limited))

    def _limit_reference(self, q: np.ndarray, dq: np.ndarray, dq_prev: np.ndarray,
                         ddq_prev: np.ndarray, touching: bool,
                         jacobian_v: np.ndarray | None) -> SafeCommand:
        """The Python reference of :meth:`limit` for a finite ``dq`` (not holding)."""
        dt = self.dt_s
        limited: list[str] = []
        out_l = dq.tolist()
        # per joint in plain floats: 7 joints x a dozen operations is cheaper than numpy calls
        q_l = np.asarray(q, dtype=float).tolist()
        vp_l = np.asarray(dq_prev, dtype=float).tolist()
        ap_l = np.asarray(ddq_prev, dtype=float).tolist()
        acc_hit = jerk_hit = vel_hit = pos_hit = False
        for i, (v, vp, ap, qi) in enumerate(zip(out_l, vp_l, ap_l, q_l, strict=True)):
            a_max, j_dt, v_max = self._a_l[i], self._jdt_l[i], self._v_l[i]
            # 2. acceleration and jerk, on speed-up only (braking: same sign, smaller magnitude)
            if v * vp < 0.0 or abs(v) > abs(vp):
                a = (v - vp) / dt
                ac = min(max(a, -a_max, ap - j_dt), a_max, ap + j_dt)
                if abs(a - ac) > self._acc_tol_l[i]:
                    v = vp + ac * dt
                    if abs(a) > a_max * self._tol:
                        acc_hit = True
                    else:
                        jerk_hit = True
            # 3. velocity (always clipped: the arm refuses even a hair over its limit)
            if abs(v) > v_max * self._tol:
                vel_hit = True
            v = min(max(v, -v_max), v_max)
            # 4. position: the speed toward a limit must still be stoppable before it
            d_up = max(self._qhi_l[i] - qi, 0.0)
            d_dn = max(qi - self._qlo_l[i], 0.0)
            v_up = min(math.sqrt(2.0 * a_max * d_up), d_up / dt)
            v_dn = min(math.sqrt(2.0 * a_max * d_dn), d_dn / dt)
            if v > v_up + 1e-12 or v < -v_dn - 1e-12:
                pos_hit = True
                v = min(max(v, -v_dn), v_up)
            out_l[i] = v
        if acc_hit:
            limited.append("acceleration")
        elif jerk_hit:
            limited.append("jerk")
        if vel_hit:
            limited.append("velocity")
        if pos_hit:
            limited.append("position")
        out = np.array(out_l)
        # 5. Cartesian hand speed
        if jacobian_v is not None:
            cap = self.config.contact_speed_m_s if touching else self.config.max_hand_speed_m_s
            v = np.asarray(jacobian_v) @ out
            speed = math.sqrt(float(v @ v))
            if speed > cap * self._tol:
                out = out * (cap / speed)
                limited.append("contact_speed" if touching else "hand_speed")
        for name in limited:
            self.counts[name] += 1
        return SafeCommand(out, (out - dq_prev) / dt, tuple(limited))

    def clamp_correction(self, delta_eps: np.ndarray) -> tuple[np.ndarray, bool]:
        """``delta_eps`` (7,) with its position part at most ``max_correction_m`` (m) and its
        quaternion part at most ``max_correction_quat`` in norm; and whether it was clamped."""
        eps = np.array(delta_eps, dtype=float, copy=True)
        if eps.shape != (7,):
            self.counts["bad_correction"] += 1
            return np.zeros(7), True
        x, y, z, a, b, c, d = eps.tolist()  # float math: 7 numbers, no numpy round trips
        if not all(map(math.isfinite, (x, y, z, a, b, c, d))):
            self.counts["bad_correction"] += 1
            return np.zeros(7), True
        clamped = False
        cap = self.config.max_correction_m
        nrm = math.sqrt(x * x + y * y + z * z)
        if nrm > cap:
            eps[0:3] *= cap / nrm
            clamped = True
        cap = self.config.max_correction_quat
        nrm = math.sqrt(a * a + b * b + c * c + d * d)
        if nrm > cap:
            eps[3:7] *= cap / nrm
            clamped = True
        if clamped:
            self.counts["correction_clamp"] += 1
        return eps, clamped

    def clip_position(self, q_cmd: np.ndarray) -> np.ndarray:
        """A position command (7,) rad clipped into the limits minus the margin."""
        return np.clip(np.asarray(q_cmd, float), self.q_lo, self.q_hi)
