"""Inverse kinematics: damped least squares on the 6-D pose error, with joint-limit avoidance.

The action selection of TPC (002 §2.2.2): from the current joints ``q`` and a target hand pose
``z_hat = [x, q_wxyz]`` (root frame), joint velocities ``theta_dot`` (rad/s) that move the hand
towards the target, with a pseudo-inverse method that "both avoids joint limits and is robust to
singularities (Baerlocher and Boulic, 2004)". One control step, :meth:`IkController.velocity`:

1. Task error ``e = [x_t - x, log3(R_t R^T)]`` (m, rad; root axes). The angular rows of the
   Jacobian and of ``e`` are scaled by ``rot_weight_m`` (m/rad) so that metres and radians are
   comparable in the least-squares metric. Desired task velocity ``v = k e + twist`` with
   ``k = min(gain, 1/dt)`` (never overshoot in one step), the feedback part capped at
   ``v_max`` / ``w_max``, ``twist`` an optional feedforward of the target's own velocity.
2. Damped least squares ``J# = V diag(s / (s^2 + lambda^2)) U^T`` from the SVD of ``J``, with
   the damping switched on only near a singularity (variable damping of Maciejewski & Klein /
   Chiaverini, as used by Baerlocher & Boulic): ``lambda^2 = (1 - (s_min/eps)^2) lambda_max^2``
   when the smallest singular value ``s_min < eps``, else 0. Far from singularities the solution
   is the exact minimum-norm one; near them it stays bounded.
3. Joint-limit avoidance, two layers (Baerlocher & Boulic's clamping plus a null-space term):
   a secondary task ``z = -null_gain * s_i^3`` (``s_i`` the joint's position in its range mapped
   to [-1, 1]) pushes joints away from their limits inside the null space ``N = I - V V^T``
   of ``J`` (exact, so it never moves the hand); then any joint that would cross
   ``[q_min + margin, q_max - margin]`` within ``dt`` is clamped to land on the bound, its
   column is removed from ``J`` (its motion subtracted from the task) and the solution
   recomputed, at most 7 times.
4. Coupled limits (iKin's shoulder-cable, torso- and forearm-clearance inequalities,
   :data:`tpc_hw.robot.limits.COUPLED_C`; ``coupled=True``): rows that the step would cross
   become a higher-priority task that lands them on their bound, and the hand task is solved in
   its null space (the priority scheme of Baerlocher & Boulic); a final guard shortens the step
   rather than cross any limit that holds now.
5. The whole vector is scaled down uniformly so that ``|dq_i| <= dq_max_i`` (the direction, and
   so the hand's path, is kept).

:meth:`IkController.solve` iterates the same step (``dt = 1``, Newton-like) from ``q0`` and from
a few seeded random starts, and returns the best :class:`IkResult`; ``reachable`` is False when
no start met the tolerances (the result is then the best effort found).

Written here rather than taken from a library: pinocchio gives the kinematics and ``log3`` but no
IK controller; the available Python IK packages (e.g. ikpy, pink) either lack the singularity-
robust damping + clamping scheme the paper names or pull in a QP solver for a 7x6 problem that
this closed form solves in tens of microseconds at 1 kHz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import lapack

from tpc_hw.robot import kernels
from tpc_hw.robot.kinematics import ArmModel, pose_error
from tpc_hw.robot.limits import COUPLED_C, COUPLED_LB, COUPLED_UB, within_coupled_limits

_gesvd = lapack.dgesvd
_NO_CLAMP = np.zeros(7, dtype=bool)
_NO_CLAMP.flags.writeable = False
NO_CLAMP = _NO_CLAMP
"""``last_clamped`` / ``last_coupled`` of a compiled step that clamped nothing (read-only)."""
_ZERO7 = np.zeros(7)
_ZERO7.flags.writeable = False
_WARM: set[tuple[type, bool]] = set()


def _packed(index: int, kind: type, doc: str) -> Any:
    """A parameter stored in the controller's packed vector at ``index``."""

    def get(self: IkController) -> Any:
        return kind(self._params[index])

    def set_(self: IkController, value: Any) -> None:
        self._params[index] = float(kind(value))

    return property(get, set_, doc=doc)


def _packed_vector(index: int, doc: str) -> Any:
    """A (7,) parameter stored in the packed vector from ``index`` (a view: writes go there)."""

    def get(self: IkController) -> np.ndarray:
        return self._params[index:index + 7]

    def set_(self: IkController, value: np.ndarray) -> None:
        self._params[index:index + 7] = value

    return property(get, set_, doc=doc)


@dataclass(frozen=True)
class IkResult:
    """Outcome of :meth:`IkController.solve`.

    ``q`` (7,) rad, inside the joint limits. ``converged``: both errors within tolerance.
    ``pos_err_m`` m and ``rot_err_rad`` rad: remaining error to the target. ``reachable``: a
    solution within tolerance was found (False: ``q`` is the best effort). ``iterations``: steps
    taken over all starts.
    """

    q: np.ndarray
    converged: bool
    pos_err_m: float
    rot_err_rad: float
    reachable: bool
    iterations: int = 0


class IkController:
    """Damped-least-squares IK with joint-limit avoidance for one :class:`ArmModel`.

    Parameters (units): ``gain`` 1/s (task-space proportional gain), ``rot_weight_m`` m/rad,
    ``damping_max`` (lambda_max, m), ``sigma_eps`` (singular-value threshold, m; the wider
    ``solve_sigma_eps`` for the full Newton steps of :meth:`solve`),
    ``null_gain`` rad/s, ``limit_margin_rad`` rad, ``v_max`` m/s and ``w_max`` rad/s (task
    velocity caps of :meth:`velocity`), ``coupled`` (keep the coupled shoulder/elbow limits).
    After each :meth:`velocity` call, ``last_error`` holds the 6-D pose error (m, rad),
    ``last_clamped`` the joints held at a box limit and ``last_coupled`` the coupled-limit rows
    that were active.
    """

    def __init__(
        self,
        model: ArmModel,
        *,
        gain: float = 5.0,
        rot_weight_m: float = 0.1,
        damping_max: float = 0.04,
        sigma_eps: float = 0.005,
        solve_sigma_eps: float = 0.02,
        null_gain: float = 0.5,
        limit_margin_rad: float = np.deg2rad(1.0),
        v_max: float = 0.3,
        w_max: float = 1.5,
        coupled: bool = True,
    ) -> None:
        if gain <= 0 or rot_weight_m <= 0 or damping_max < 0 or sigma_eps <= 0:
            raise ValueError("gain, rot_weight_m, sigma_eps must be > 0 and damping_max >= 0")
        self.model = model
        # the kernel's constants live in one packed vector (one argument to unbox per cycle,
        # :func:`kernels.ik_step_kernel`); the public parameters read and write it
        n_c = COUPLED_C.shape[0]
        self._params = np.zeros(kernels.params_size(n_c))
        pr = self._params
        self.gain = float(gain)
        self.rot_weight_m = float(rot_weight_m)
        self.damping_max = float(damping_max)
        self.sigma_eps = float(sigma_eps)
        self.solve_sigma_eps = float(solve_sigma_eps)
        self.null_gain = float(null_gain)
        self.v_max = float(v_max)
        self.w_max = float(w_max)
        lim = model.limits
        self.coupled = bool(coupled)
        self._margin = float(limit_margin_rad)
        self.q_lo = lim.q_min + limit_margin_rad
        self.q_hi = lim.q_max - limit_margin_rad
        self.dq_max = lim.dq_max.copy()
        self._inv_dq_max = pr[kernels.P_C + 2 * n_c:kernels.P_C + 2 * n_c + 7]
        self._inv_dq_max[:] = 1.0 / self.dq_max
        self._mid = pr[kernels.P_MID:kernels.P_MID + 7]
        self._mid[:] = 0.5 * (lim.q_min + lim.q_max)
        self._inv_half = pr[kernels.P_INV_HALF:kernels.P_INV_HALF + 7]
        self._inv_half[:] = 2.0 / (lim.q_max - lim.q_min)
        self._w = pr[kernels.P_W6:kernels.P_W6 + 6]
        self._w[:] = [1.0, 1.0, 1.0, rot_weight_m, rot_weight_m, rot_weight_m]
        self._w_col = self._w[:, None]
        self.last_error = np.full(6, np.nan)
        self.last_clamped = np.zeros(7, dtype=bool)
        self.last_coupled = np.zeros(7, dtype=bool)
        self.use_kernel = True
        """Run the compiled kernel (:mod:`tpc_hw.robot.kernels`) for the common case of
        :meth:`velocity_at`; False: the numpy reference only (same result to rounding)."""
        self._c_lb = pr[kernels.P_C:kernels.P_C + n_c]
        self._c_lb[:] = COUPLED_LB + self._margin
        self._c_ub = pr[kernels.P_C + n_c:kernels.P_C + 2 * n_c]
        self._c_ub[:] = COUPLED_UB - self._margin
        self._warm_kernel()

    gain = _packed(kernels.P_GAIN, float, "task-space proportional gain, 1/s")
    v_max = _packed(kernels.P_V_MAX, float, "linear task velocity cap, m/s")
    w_max = _packed(kernels.P_W_MAX, float, "angular task velocity cap, rad/s")
    null_gain = _packed(kernels.P_NULL_GAIN, float, "joint-limit avoidance gain, rad/s")
    sigma_eps = _packed(kernels.P_SIGMA_EPS, float, "singular-value threshold of velocity, m")
    damping_max = _packed(kernels.P_DAMPING_MAX, float, "lambda_max, m")
    coupled = _packed(kernels.P_COUPLED, bool, "keep the coupled shoulder/elbow limits")
    q_lo = _packed_vector(kernels.P_Q_LO, "lower box limit with the margin (7,), rad")
    q_hi = _packed_vector(kernels.P_Q_HI, "upper box limit with the margin (7,), rad")

    def _warm_kernel(self) -> None:
        """Compile (or load from numba's cache) the kernel for this model's array layouts now,
        once per process, so that no control cycle pays for it."""
        key = (type(self.model), self.coupled)
        if key in _WARM:
            return
        fkj = getattr(self.model, "fk_jacobian", None)
        if fkj is None:
            return
        q = np.clip(self._mid, self.q_lo, self.q_hi)
        p, R, J = fkj(q)
        self.velocity_at(q, p, R, J, np.concatenate([p + 0.01, [1.0, 0.0, 0.0, 0.0]]), 0.01)
        c = np.ascontiguousarray  # the loop's layouts (another would compile inside a cycle)
        self.velocity_into(c(q, dtype=float), c(p, dtype=float), c(R, dtype=float),
                           c(J, dtype=float), np.concatenate([p + 0.01, [1.0, 0.0, 0.0, 0.0]]),
                           0.01, np.empty(7))
        self.last_error = np.full(6, np.nan)
        self.last_clamped = np.zeros(7, dtype=bool)
        self.last_coupled = np.zeros(7, dtype=bool)
        _WARM.add(key)

    # -- the damped least-squares core ------------------------------------------------------------
    def _dls(self, J: np.ndarray, v: np.ndarray, z: np.ndarray, eps: float) -> np.ndarray:
        """``J# v + (I - J# J) z`` with variable damping (J already weighted)."""
        U, s, Vt, info = _gesvd(J, compute_uv=1, full_matrices=0)
        if info != 0:  # LAPACK did not converge: fall back to numpy's driver
            U, s, Vt = np.linalg.svd(J, full_matrices=False)
        s_min = float(s[-1])
        lam2 = 0.0
        if s_min < eps:
            lam2 = (1.0 - (s_min / eps) ** 2) * self.damping_max**2
        f = s / (s * s + lam2)
        # J# v + (I - V V^T) z: the exact projector on the null space of J (the rows of Vt span
        # its row space), so the secondary task never leaks into the hand's motion
        return Vt.T @ (f * (U.T @ v) - Vt @ z) + z

    def _avoidance(self, q: np.ndarray) -> np.ndarray:
        s = np.minimum(np.maximum((q - self._mid) * self._inv_half, -1.0), 1.0)
        return (-self.null_gain) * (s * s * s)

    def _box_step(
        self,
        q: np.ndarray,
        Jw: np.ndarray,
        vw: np.ndarray,
        dt: float,
        z: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        eps: float,
    ) -> np.ndarray:
        """DLS solution (rad/s) with Baerlocher & Boulic clamping at the box limits lo/hi."""
        dq = self._dls(Jw, vw, z, eps)
        nxt = q + dq * dt
        over = (nxt > hi) & (dq > 0)
        under = (nxt < lo) & (dq < 0)
        if not (over.any() or under.any()):
            self.last_clamped = _NO_CLAMP
            return dq
        # put the offending joints on their bound, drop their columns, re-solve the rest for
        # what is left of the task
        active = np.ones(7, dtype=bool)
        for _ in range(7):
            dq[over] = np.maximum(hi[over] - q[over], 0.0) / dt
            dq[under] = np.minimum(lo[under] - q[under], 0.0) / dt
            active &= ~(over | under)
            if not active.any():
                break
            fixed = ~active
            rhs = vw - Jw[:, fixed] @ dq[fixed]
            dq[active] = self._dls(Jw[:, active], rhs, z[active], eps)
            nxt = q + dq * dt
            over = active & (nxt > hi) & (dq > 0)
            under = active & (nxt < lo) & (dq < 0)
            if not (over.any() or under.any()):
                break
        self.last_clamped = ~active
        return dq

    def _step(
        self,
        q: np.ndarray,
        J: np.ndarray,
        v: np.ndarray,
        dt: float,
        z: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        eps: float,
        c_margin: float,
    ) -> np.ndarray:
        """One limited DLS solution (rad/s) for task velocity ``v`` over ``dt`` s.

        Box limits lo/hi by clamping; coupled limits (``lb + c_margin <= C q <= ub - c_margin``)
        by solving the task in the null space of the rows that would be crossed (a higher-
        priority task that lands them on their bound); finally the step is shortened, if need
        be, so that no limit satisfied now is crossed (a last guard, never expected to bite).
        """
        Jw = J * self._w_col
        vw = v * self._w
        dq = self._box_step(q, Jw, vw, dt, z, lo, hi, eps)
        if not self.coupled:
            return dq
        clb, cub = COUPLED_LB + c_margin, COUPLED_UB - c_margin
        c = COUPLED_C @ q
        r = COUPLED_C @ dq
        nxt = c + r * dt
        hit_lo = (nxt < clb) & (r < 0)
        hit_hi = (nxt > cub) & (r > 0)
        hit = hit_lo | hit_hi
        if hit.any():
            self.last_coupled = hit
            Ca = COUPLED_C[hit]
            ra = (np.where(hit_lo, clb, cub) - c)[hit] / dt
            Ca_pinv = np.linalg.pinv(Ca)
            dq0 = Ca_pinv @ ra
            Na = np.eye(7) - Ca_pinv @ Ca
            dq = dq0 + Na @ self._box_step(q + dq0 * dt, Jw @ Na, vw - Jw @ dq0, dt, Na @ z,
                                           lo, hi, eps)
            # the last guard: shorten the step rather than cross a limit that holds now
            t = 1.0
            for x, rate, a_lo, a_hi in ((q, dq, lo, hi), (c, COUPLED_C @ dq, clb, cub)):
                inside = (x >= a_lo) & (x <= a_hi)
                step = rate * dt
                with np.errstate(divide="ignore", invalid="ignore"):  # 1e-9: rounding slack
                    t_lo = np.where(inside & (step < 0), (a_lo - 1e-9 - x) / step, np.inf)
                    t_hi = np.where(inside & (step > 0), (a_hi + 1e-9 - x) / step, np.inf)
                t = min(t, float(np.min(t_lo)), float(np.min(t_hi)))
            dq = dq * max(0.0, t)
        else:
            self.last_coupled = _NO_CLAMP
        return dq

    def _random_start(self, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Uniform in the box, and inside the coupled limits when they are kept (bounded tries)."""
        q = rng.uniform(lo, hi)
        for _ in range(50):
            if not self.coupled or within_coupled_limits(q):
                break
            q = rng.uniform(lo, hi)
        return q

    # -- public API ---------------------------------------------------------------------------
    def velocity(
        self,
        q: np.ndarray,
        target_pose: np.ndarray,
        dt: float,
        twist: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joint velocity (7,) rad/s for one control period ``dt`` (s) towards ``target_pose``.

        ``q`` (7,) rad; ``target_pose`` 7-D ``[x, y, z, qw, qx, qy, qz]`` in the root frame;
        ``twist`` (optional, (6,)): the target's own velocity ``[v (m/s), w (rad/s)]`` in root
        axes, fed forward so that a moving target is tracked without the ``|v| / gain`` lag.
        The result respects the joint velocity limits and keeps ``q + dq * dt`` inside the
        position limits (minus the margin) for joints that start inside them. ValueError for a
        non-positive ``dt``, a non-finite ``q`` or target, or a zero quaternion.
        """
        q = np.asarray(q, dtype=float)
        p, R, J = self.model.fk_jacobian(q)
        return self.velocity_at(q, p, R, J, target_pose, dt, twist)

    def velocity_at(
        self,
        q: np.ndarray,
        p: np.ndarray,
        R: np.ndarray,
        J: np.ndarray,
        target_pose: np.ndarray,
        dt: float,
        twist: np.ndarray | None = None,
    ) -> np.ndarray:
        """:meth:`velocity` from the kinematics the caller already has at ``q``.

        ``p`` (3,) m, ``R`` (3, 3), ``J`` (6, 7): hand position, rotation and Jacobian at ``q``
        (``ArmModel.fk_jacobian(q)``), so a control cycle needs one kinematics pass, not two.
        """
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if self.use_kernel and twist is None:
            q = np.asarray(q, dtype=float)
            target = np.asarray(target_pose, dtype=float)
            if target.shape == (7,) and q.shape == (7,) and np.shape(J) == (6, 7):
                dq = np.empty(7)
                e = np.empty(6)
                st = kernels.ik_velocity_kernel(
                    q, np.asarray(p, dtype=float), np.asarray(R, dtype=float),
                    np.asarray(J, dtype=float), target, float(dt), self.gain, self.v_max,
                    self.w_max, self._w, self._mid, self._inv_half, self.null_gain, self.q_lo,
                    self.q_hi, self.sigma_eps, self.damping_max, self.coupled, COUPLED_C,
                    self._c_lb, self._c_ub, self._inv_dq_max, dq, e,
                )
                if st == kernels.OK:
                    self.last_error = e
                    self.last_clamped = _NO_CLAMP
                    self.last_coupled = _NO_CLAMP
                    return dq
                # a limit is hit (or bad input): the reference code below decides
        return self._velocity_reference(q, p, R, J, target_pose, dt, twist)

    def velocity_into(self, q: np.ndarray, p: np.ndarray, R: np.ndarray, J: np.ndarray,
                      target_pose: np.ndarray, dt: float, out: np.ndarray) -> np.ndarray:
        """:meth:`velocity_at` for the control loop: float64 C-contiguous ``q`` (7,), ``p``
        (3,), ``R`` (3, 3), ``J`` (6, 7), ``target_pose`` (7,) (the caller's buffers, not
        checked) and ``out`` (7,), written and returned when the compiled step finishes; else
        the result of :meth:`velocity_at` (a new array). The same numbers as
        :meth:`velocity_at`, with one packed argument instead of the controller's constants.
        ``out`` returned means finite (the compiled step checks it)."""
        if self.use_kernel and dt > 0:
            e = np.empty(6)
            if kernels.ik_step_kernel(q, p, R, J, target_pose, dt, self._params, COUPLED_C,
                                      out, e) == kernels.OK:
                self.last_error = e
                self.last_clamped = _NO_CLAMP
                self.last_coupled = _NO_CLAMP
                return out
        return self.velocity_at(q, p, R, J, target_pose, dt)

    def _velocity_reference(self, q: np.ndarray, p: np.ndarray, R: np.ndarray, J: np.ndarray,
                            target_pose: np.ndarray, dt: float,
                            twist: np.ndarray | None = None) -> np.ndarray:
        """The numpy reference of :meth:`velocity_at` (every case, limits included)."""
        e = pose_error(target_pose, p, R)
        if not np.isfinite(e).all():
            raise ValueError(f"non-finite pose error: q {q!r}, target {target_pose!r}")
        self.last_error = e
        k = min(self.gain, 1.0 / dt)
        v = k * e
        lin, ang = v[:3], v[3:]
        n_lin = math.sqrt(lin @ lin)
        if n_lin > self.v_max:
            lin *= self.v_max / n_lin
        n_ang = math.sqrt(ang @ ang)
        if n_ang > self.w_max:
            ang *= self.w_max / n_ang
        if twist is not None:  # feedforward is not capped: dq_max bounds the result anyway
            v += np.asarray(twist, dtype=float)
        dq = self._step(
            q, J, v, dt, self._avoidance(q), self.q_lo, self.q_hi, self.sigma_eps, self._margin
        )
        ratio = float((np.abs(dq) * self._inv_dq_max).max())
        if ratio > 1.0:
            dq /= ratio
        return dq

    def solve(
        self,
        q0: np.ndarray,
        target_pose: np.ndarray,
        *,
        tol_pos_m: float = 1e-3,
        tol_rot_rad: float = np.deg2rad(1.0),
        max_iters: int = 150,
        restarts: int = 6,
        max_step_rad: float = 0.25,
        seed: int = 0,
    ) -> IkResult:
        """Joint positions reaching ``target_pose`` (root frame) from ``q0``, or the best effort.

        Iterates the DLS step with ``dt = 1`` (each joint step capped at ``max_step_rad``) from
        ``q0`` (clipped into the limits), then from up to ``restarts`` random starts drawn with
        ``seed``; stops at the first start that meets both tolerances. Joint limits are kept by
        the clamping alone (no null-space term: it would fight the last millimetre), and the
        solution may lie on a limit.
        """
        target = np.asarray(target_pose, dtype=float)
        if target.shape != (7,) or not np.all(np.isfinite(target)):
            raise ValueError(f"target_pose must be a finite (7,) pose, got {target_pose!r}")
        rng = np.random.default_rng(seed)
        lo, hi = self.model.limits.q_min, self.model.limits.q_max
        starts = [np.clip(np.asarray(q0, dtype=float), lo, hi)]
        best: tuple[float, np.ndarray, float, float] | None = None
        iters = 0
        for attempt in range(restarts + 1):
            q = starts[0] if attempt == 0 else self._random_start(rng, lo, hi)
            stall = 0
            prev = np.inf
            for _ in range(max_iters):
                p, R, J = self.model.fk_jacobian(q)
                e = pose_error(target, p, R)
                pe, re = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
                cost = pe + self.rot_weight_m * re
                if best is None or cost < best[0]:
                    best = (cost, q.copy(), pe, re)
                if pe <= tol_pos_m and re <= tol_rot_rad:
                    return IkResult(q.copy(), True, pe, re, True, iters)
                stall = stall + 1 if cost > 0.999 * prev else 0
                prev = min(prev, cost)
                if stall >= 15:
                    break
                iters += 1
                dq = self._step(q, J, e, 1.0, _ZERO7, lo, hi, self.solve_sigma_eps, 0.0)
                m = np.max(np.abs(dq))
                if m > max_step_rad:
                    dq *= max_step_rad / m
                q = np.clip(q + dq, lo, hi)
        assert best is not None
        _, q_best, pe, re = best
        return IkResult(q_best, False, pe, re, False, iters)
