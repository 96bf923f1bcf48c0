"""The real-time TPC loop: Algorithm 1 of 002 on the device interfaces.

One call of :meth:`TpcLoop.run` is one execution-correction(-adaptation) cycle::

    delta <- 0
    every period, at absolute deadlines t0 + k T on the injected clock:
        q       <- arm.read_latest()                      measured joints (rad)
        zhat    <- GMR(tau) + delta_lambda                 002 eq 2.3-2.5 (off in reuse mode)
        target  <- zhat + delta
        for each correction source:                        touchpads (matrix M), skin, scripted
            delta_eps <- clamp(source.correction(...))     one correction is bounded (safety)
            target <- target + delta_eps ; delta <- delta + delta_eps
        dq_ik   <- IK velocity toward target               damped least squares
        dq      <- ruckig(dq_ik) -> safety                 jerk-limited, limits, contact speed cap
        arm.send_velocity(dq)
        record z^t = f(q), delta, corrected                for refine (weights) or reuse (shift)
        tau <- tau + T   (not while correcting if pause_while_correcting: 002 footnote 2)
    refine: (pi, D) <- tpc.refine(pi, D, execution)
    reuse:  (pi', D') <- tpc.reuse(pi, D, execution)   (pi kept unchanged)

Hold: a stale or failed device (any :class:`~tpc_hw.errors.DeviceError` from the arm or a
source) stops the arm (zero velocity), tau stops, the reason is kept; when every device is
fresh again the smoother restarts from the measured state (no jump). A hold longer than
``hold_timeout_s`` ends the execution (``result.aborted`` says why). :meth:`TpcLoop.estop` is
callable from any thread.

Operator pause: :meth:`TpcLoop.pause` (any thread) holds the arm like a device fault until
:meth:`TpcLoop.resume` (bounded by ``max_pause_s``); motion restarts from the measured state.

tau advances one period per executed cycle: a missed deadline slows the execution down rather
than skipping policy time, so every tau of the grid gets its recorded pose.

Observers: ``loop.on_event`` is a list of callables ``fn(event, t_ns, arm, fields)`` called in
the loop thread (only when the list is not empty) with ``event`` one of :data:`LOOP_EVENTS`:
``prediction`` (every executed cycle and arm: ``tau`` s, GMR ``mean`` and commanded ``target``
poses, root frame), ``delta`` (``tau``, accumulated correction), ``correction`` (each clamped
``delta_eps`` with its ``source`` name), ``hold`` (``reason``, ``released``; arm ``""``: every
arm holds). ``t_ns`` is the loop clock. The arrays are the loop's own (it may reuse them the
next cycle): an observer copies what it keeps. An observer's exception is logged, never stops
the loop.

Timing: each cycle records the wake-up lateness (jitter) on the loop clock, the compute time
and per-stage times on the host's ``perf_counter_ns`` (also with the simulated clock), and
counts missed deadlines (compute ended after the next deadline; late ticks are skipped, the
schedule stays absolute). With :class:`~tpc_hw.clock.SimClock` the loop runs as fast as the
computation allows and is deterministic.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tpc_hw.clock import Clock, MonotonicClock
from tpc_hw.control.cycle_kernel import front_kernel, ik_clip_kernel, lane_buffer, lane_views
from tpc_hw.control.cycle_kernel import warm as warm_cycle_kernels
from tpc_hw.control.final_hold import blend_final_hold, realised_end_delta
from tpc_hw.control.ft_guard import FtGuard
from tpc_hw.control.poses import align_quat, normalize_pose, pose_add, quat_from_matrix
from tpc_hw.control.predict_kernel import OK as PREDICT_OK
from tpc_hw.control.predict_kernel import (
    correction_add_kernel,
    hand_pose_kernel,
    pose_add_into,
    predict_kernel,
)
from tpc_hw.control.predict_kernel import warm as warm_predict_kernel
from tpc_hw.control.safety import HoldEvent, SafetyConfig, SafetySupervisor
from tpc_hw.control.safety_kernel import CORRECTION_BAD
from tpc_hw.control.scheduler import ArmChannel, CycleScheduler, LoopStats
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.smoothing import JointSmoother
from tpc_hw.control.sources import CorrectionSource, source_device, sources_technique
from tpc_hw.errors import ConfigError, DeviceError, TpcHwError
from tpc_hw.interfaces import ArmJoints, State
from tpc_hw.robot.ik import NO_CLAMP
from tpc_hw.robot.kernels import OK as IK_OK
from tpc_hw.robot.kinematics_kernel import chain_pass_pose
from tpc_hw.robot.limits import COUPLED_C
from tpc_hw.robot.models import check_one_limits

log = logging.getLogger("tpc_hw.control.loop")

_S7 = (7,)
_F8 = np.dtype(np.float64)

LOOP_EVENTS: tuple[str, ...] = ("prediction", "delta", "correction", "hold")
"""What the loop tells its ``on_event`` observers (see the module docstring)."""
LoopEventFn = Callable[[str, int, str, dict[str, Any]], None]

EXECUTION_FORMAT = "tpc-execution"
EXECUTION_VERSION = 1

STAGES: tuple[str, ...] = (
    "read",
    "predict",
    "correct",
    "ik",
    "smooth",
    "safety",
    "command",
    "record",
)


class PolicyLike(Protocol):
    """What the loop needs from ``tpc_hw.policy.tpc.Policy``."""

    @property
    def duration_s(self) -> float: ...

    def predict(self, tau: float) -> tuple[np.ndarray, np.ndarray]: ...

    def predict_batch(self, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class ModelLike(Protocol):
    def fk(self, q: np.ndarray) -> np.ndarray: ...

    def jacobian(self, q: np.ndarray) -> np.ndarray: ...


class IkLike(Protocol):
    def velocity(self, q: np.ndarray, target_pose: np.ndarray, dt: float) -> np.ndarray: ...


DeltaLambda = Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray]


@dataclass
class LoopResult:
    """One execution: the recorded ``z^t`` and, if a dataset was given, the adapted policy.

    ``taus`` (T,) s, ``poses`` (T, 7) executed hand poses (measured, root frame, wxyz),
    ``deltas`` (T, 7) accumulated correction, ``corrected`` (T,) bool (a correction arrived at
    that tau), ``followed_mean`` (delta_lambda off). ``aborted``: why the execution ended early
    (None if it completed). ``holds``: every hold with its reason.
    """

    taus: np.ndarray
    poses: np.ndarray
    deltas: np.ndarray
    corrected: np.ndarray
    followed_mean: bool
    stats: LoopStats
    holds: list[HoldEvent]
    aborted: str | None = None
    policy: Any = None
    dataset: Any = None
    safety_counts: dict[str, int] = field(default_factory=dict)
    technique: str = "touchpad_correction"
    note: str = ""
    arm: str = ""
    """Name of the arm this execution drove."""
    relative_to: str | None = None
    """The arm whose hand frame the policy lives in (None: root frame)."""
    frame_poses: np.ndarray | None = None
    """(T, 7) measured pose (root) of the ``relative_to`` hand at each tau, or None."""

    def relative_execution(self, hemisphere: np.ndarray | None = None) -> Any:
        """The execution re-expressed in the recorded frames of the ``relative_to`` hand
        (poses ``p' = R^T (p - t)``, ``q' = q_F^* q``; deltas by ``J^T``, J orthogonal), the
        frame of a relative policy's dataset. ``hemisphere`` (4,): quaternions (and their
        increments) are flipped into it (q and -q are one rotation), e.g. the dataset's mean."""
        from tpc_hw.policy.dataset import Source
        from tpc_hw.policy.frames import pose_in_frame
        from tpc_hw.policy.tpc import Execution

        if self.frame_poses is None:
            raise ValueError("this execution's policy is in the root frame (no frame poses)")
        poses = pose_in_frame(self.poses, self.frame_poses)
        deltas = np.empty_like(self.deltas)
        for i, (f, d) in enumerate(zip(self.frame_poses, self.deltas, strict=True)):
            deltas[i, :3] = _rotation(f[3:]).T @ d[:3]
            deltas[i, 3:] = _quat_left(f[3:]).T @ d[3:]
        if hemisphere is not None:
            flip = np.where(poses[:, 3:] @ np.asarray(hemisphere, dtype=float) < 0, -1.0, 1.0)
            poses[:, 3:] *= flip[:, None]
            deltas[:, 3:] *= flip[:, None]
        return Execution(
            source=Source(technique=self.technique),
            taus=self.taus,
            poses=poses,
            deltas=deltas,
            corrected=self.corrected,
            followed_mean=self.followed_mean,
        )

    @property
    def execution(self) -> Any:
        """The agreed ``tpc_hw.policy.tpc.Execution`` of this run."""
        from tpc_hw.policy.dataset import Source
        from tpc_hw.policy.tpc import Execution

        return Execution(
            source=Source(technique=self.technique),
            taus=self.taus,
            poses=self.poses,
            deltas=self.deltas,
            corrected=self.corrected,
            followed_mean=self.followed_mean,
        )

    @property
    def completed(self) -> bool:
        return self.aborted is None

    def save(self, path: str | Path) -> None:
        """Write the recorded execution (versioned ``.npz``, atomic, no pickle)."""
        from tpc_hw.store import save_arrays

        save_arrays(
            path,
            EXECUTION_FORMAT,
            EXECUTION_VERSION,
            {
                "taus": self.taus,
                "poses": self.poses,
                "deltas": self.deltas,
                "corrected": self.corrected,
                "compute_ns": self.stats.compute_ns,
                "jitter_ns": self.stats.jitter_ns,
                "stage_ns": self.stats.stage_ns,
            },
            {
                "followed_mean": self.followed_mean,
                "aborted": self.aborted,
                "technique": self.technique,
                "rate_hz": self.stats.rate_hz,
                "missed_deadlines": self.stats.missed_deadlines,
                "holds": [[h.t_ns, h.reason, h.released_ns] for h in self.holds],
            },
        )

    @staticmethod
    def load_execution(path: str | Path) -> Any:
        """The ``tpc_hw.policy.tpc.Execution`` stored by :meth:`save`."""
        from tpc_hw.policy.dataset import Source
        from tpc_hw.policy.tpc import Execution
        from tpc_hw.store import load_arrays

        meta, a = load_arrays(path, EXECUTION_FORMAT, EXECUTION_VERSION)
        return Execution(
            taus=a["taus"],
            poses=a["poses"],
            deltas=a["deltas"],
            corrected=a["corrected"],
            followed_mean=bool(meta["followed_mean"]),
            source=Source(technique=str(meta.get("technique", "touchpad_correction"))),
        )


def _default_delta_lambda() -> DeltaLambda:
    from tpc_hw.policy.tpc import delta_lambda

    def fn(mu: np.ndarray, sigma: np.ndarray, z: np.ndarray, lambda_max: float) -> np.ndarray:
        return delta_lambda(mu, sigma, z, lambda_max=lambda_max)

    return fn


@dataclass
class ArmTask:
    """One arm of a loop: its device, policy, kinematics, IK and correction sources.

    ``sources``: the correction sources mounted on this arm (a touchpad or skin patch is
    mounted on one arm; ``[devices.NAME] mounted_on`` in the rig says which): their increments
    go to this arm only. ``relative_to``: name of another arm of the same loop; the policy then
    lives in that hand's frame (002 Sec 3.5, :mod:`tpc_hw.policy.frames`) and is brought to the
    root frame every cycle with that hand's *measured* pose (FK of its measured joints), not its
    planned path. ``safety``, ``delta_lambda``, ``technique``: as for :class:`TpcLoop`.

    ``ft``: the arm's upper-arm force/torque sensor (a ``ForceTorque`` device), checked every
    cycle by ``ft_guard`` (:class:`~tpc_hw.control.ft_guard.FtGuard`, default limits): a wrench
    beyond its limits outside expected contact (no correction source touching any arm), or
    beyond the contact limits during it, or a missing/stale reading, holds every arm with the
    guard's reason. The external wrench is the reading minus the gravity load of the arm below
    the sensor (``ft_load``, e.g. :class:`~tpc_hw.robot.ft_load.FtLoadModel`, at the measured
    q) minus the residual measured at the first cycle of the execution (offset error and drift:
    the arm must start still and untouched, as a real FT guard biases itself).
    """

    arm: ArmJoints
    policy: PolicyLike
    model: ModelLike
    ik: IkLike
    sources: Sequence[CorrectionSource] = ()
    safety: SafetyConfig | None = None
    delta_lambda: DeltaLambda | None = None
    technique: str | None = None
    relative_to: str | None = None
    ft: Any = None
    ft_guard: FtGuard | None = None
    ft_load: Any = None


@dataclass
class MultiArmResult:
    """One execution of a :class:`MultiArmLoop`: a :class:`LoopResult` per arm (by arm name,
    on one tau grid), the shared timing, and why the execution ended early (None if it
    completed; a hold or e-stop of one arm ends it for all)."""

    arms: dict[str, LoopResult]
    stats: LoopStats
    aborted: str | None = None

    def __getitem__(self, name: str) -> LoopResult:
        return self.arms[name]

    @property
    def completed(self) -> bool:
        return self.aborted is None


class _Lane:
    """Per-arm state of a running loop (the loop's own; not public)."""

    def __init__(self, task: ArmTask, dt_s: float, config: LoopConfig) -> None:
        self.task = task
        self.arm = task.arm
        self.policy = task.policy
        self.model = task.model
        self.ik = task.ik
        self.sources = list(task.sources)
        limits = task.arm.limits
        check_one_limits(task.arm, task.model, task.ik)  # IK, safety, smoother: the arm's own
        warm_predict_kernel()  # compile (or load numba's cache) now, never inside a cycle
        warm_cycle_kernels()
        self.safety = SafetySupervisor(limits, dt_s, task.safety, stop=self._stop_arm)
        self.smoother = JointSmoother(limits, dt_s, scale=config.smoothing_scale)
        self.channel = ArmChannel(task.arm, self.smoother, self.safety)
        self.name = self.channel.name
        self.ft = task.ft
        self.ft_guard = task.ft_guard or (FtGuard() if task.ft is not None else None)
        self.ft_load = task.ft_load
        self.ft_bias: np.ndarray | None = None
        self.delta_lambda = task.delta_lambda
        self.jac_v = getattr(task.model, "fk_jacobian", None)
        chain = getattr(task.model, "chain", None) if self.jac_v is not None else None
        self.chain = np.ascontiguousarray(chain, dtype=float) if chain is not None else None
        self._nq = (self.chain.shape[0] - 2,) if self.chain is not None else ()
        # one kinematics pass per cycle: the IK reuses the loop's placement and Jacobian
        self.ik_kin = getattr(task.ik, "velocity_at", None)
        # ... and, with the lane's own buffers, the IK's packed compiled step (velocity_into)
        self.ik_into = getattr(task.ik, "velocity_into", None) if self.ik_kin else None
        self.ik_C = np.ascontiguousarray(COUPLED_C, dtype=float)  # the packed step's C
        self.kin_fast = False
        """This cycle's kinematics ran the compiled pass into the lane's buffers."""
        technique = task.technique
        if technique is None:
            technique = sources_technique(self.sources)
        self.technique = technique
        self.ref: _Lane | None = None
        # per run
        self.table: tuple[np.ndarray, np.ndarray] | None = None
        self.sigma_inv: np.ndarray | None = None
        self.dl: DeltaLambda | None = None
        self.delta = np.zeros(7)
        self.state: Any = None
        n_joints = len(limits.q_min)  # from the arm's model, never a literal
        self.q = np.zeros(n_joints)
        self.p = self.R = self.J = None
        self.pose_now = np.zeros(7)
        self.target = np.zeros(7)
        # the kernel path's preallocated per-cycle buffers (predict_kernel), views of one
        # packed lane buffer (cycle_kernel: the fused calls take the buffer)
        self.use_kernel = True
        self._buf = lane_buffer(n_joints)
        views = lane_views(self._buf, n_joints)
        self._pose_buf = views["pose"]
        self._target_buf = views["target"]
        self._work = views["work"]
        self._p = views["p"]  # the kinematics pass (chain_pass_pose)
        self._R = views["R"]
        self._J = views["J"]
        self._Jv = self._J[:3]  # its linear rows (a view: the pass writes _J in place)
        self._R_w = views["R_w"]
        self._no_ref = (np.zeros(7), np.eye(3))
        self.hemi = np.zeros(4)
        """A relative policy's root-frame mean quaternion of the last cycle (zeros before the
        first): the next cycle's mean is put in its hemisphere (:func:`_to_root`)."""
        self._no_ref_buf = lane_buffer(n_joints)  # the fused call's reference when there is none
        self._no_sigma = np.eye(7)[None]  # (1, 7, 7): the fused call's Sigma^-1 without dl
        self.fused = False
        """This run takes the fused calls (:meth:`fusable`, decided in ``_execute``)."""
        self.ik_fused = False
        """This cycle's IK step and velocity clip ran in one call (the smoother's target set)."""
        self.touching = False
        self.got = False
        self.activated_here = False
        self.dq_ik = np.zeros(n_joints)
        self._dq_ik_buf = np.zeros(n_joints)
        self.dq_s = np.zeros(n_joints)
        self.cmd: Any = None

    def check_ft(self, contact: bool, max_age_s: float) -> str | None:
        """The FT guard on this arm's sensor (:class:`ArmTask`); the hold reason or None."""
        try:
            frame = self.ft.read_latest(max_age_s)
        except DeviceError as exc:
            return f"{self.name}: FT sensor: {exc}"
        w = np.concatenate([np.asarray(frame.force, float), np.asarray(frame.torque, float)])
        load = self.ft_load.gravity_wrench(self.q) if self.ft_load is not None else 0.0
        if self.ft_bias is None and np.all(np.isfinite(w)):  # first reading: still, untouched
            self.ft_bias = w - load
        bias = self.ft_bias if self.ft_bias is not None else 0.0
        verdict = self.ft_guard.check(frame, contact, expected=load + bias)
        return f"{self.name}: {verdict.reason}" if verdict.hold else None

    def prepare(self, taus: np.ndarray, duration: float, follows_mean: bool, cfg: LoopConfig
                ) -> None:
        self.delta = np.zeros(7)
        self.hemi[:] = 0.0  # the root-frame mean's hemisphere: chosen on the first cycle
        self.ft_bias = None
        self.dl = None
        if not follows_mean:
            self.dl = self.delta_lambda or _default_delta_lambda()
        self.table = None
        self.sigma_inv = None
        own = float(self.policy.duration_s)
        if cfg.precompute_gmr:  # GMR depends on tau only, and the tau grid is known
            try:
                mus, sigmas = self.policy.predict_batch(np.minimum(np.append(taus, duration), own))
                self.table = (np.asarray(mus, dtype=float), np.asarray(sigmas, dtype=float))
            except (TpcHwError, ValueError, np.linalg.LinAlgError):
                self.table = None  # per cycle then: the failing tau holds the arm with its reason
        if self.table is not None and self.dl is not None and self.delta_lambda is None:
            # lambda^2 = Delta^T Sigma^-1 Delta (002 eq 2.5) with Sigma^-1 of the grid taken
            # once: the 7x7 solve of tpc.delta_lambda leaves the cycle
            with np.errstate(all="ignore"):
                try:
                    inv = np.linalg.inv(self.table[1])
                except np.linalg.LinAlgError:
                    inv = None  # a singular Sigma: tpc.delta_lambda reports it per cycle
            if inv is not None and np.isfinite(inv).all():
                self.sigma_inv = inv

    def fusable(self, earlier: Sequence[_Lane]) -> bool:
        """Whether this run's cycles can take the fused calls (:mod:`~tpc_hw.control.cycle_kernel`)
        with the same numbers as the separate ones: the kernel path of every stage (a packed
        chain, the GMR grid with its ``Sigma^-1`` when delta_lambda is on, the IK's packed
        step) and a reference hand, if any, fused too and placed before this arm (``earlier``:
        the arms before it), so its pose is this cycle's as the separate order has it."""
        ok = (
            self.use_kernel
            and self.chain is not None
            and self.table is not None
            and (self.dl is None or self.sigma_inv is not None)
            and self.ik_into is not None
            and getattr(self.ik, "_params", None) is not None
            and (self.ref is None or (self.ref.fused and self.ref in earlier))
        )
        if ok:
            assert self.table is not None
            self._mus = np.ascontiguousarray(self.table[0], dtype=float)
            self._sinv = (np.ascontiguousarray(self.sigma_inv, dtype=float)
                          if self.dl is not None else self._no_sigma)
            self._ref_buf = self.ref._buf if self.ref is not None else self._no_ref_buf
        return ok

    def front(self, j: int, lambda_max: float) -> bool:
        """:meth:`kinematics` and :meth:`predict` in one compiled call
        (:func:`~tpc_hw.control.cycle_kernel.front_kernel`; a fused run, C-order float64 ``q``
        of the chain's length); False if the prediction is not finite."""
        st = front_kernel(self.chain, self.q, self._buf, self._mus, self._sinv, j,
                          self.dl is not None, self.delta, float(lambda_max), self.ref is not None,
                          self._ref_buf, self.hemi)
        self.p, self.R, self.J = self._p, self._R, self._J
        self.pose_now = self._pose_buf
        self.target = self._target_buf
        self.kin_fast = True
        return st == PREDICT_OK

    def kinematics(self) -> None:
        """FK (and Jacobian) of the measured joints: ``p``, ``R``, ``J``, ``pose_now`` (root).

        With the model's packed chain (``ArmModel.chain``) one compiled call
        (:func:`~tpc_hw.robot.kinematics_kernel.chain_pass_pose`) writes the lane's buffers:
        the numbers of ``fk_jacobian`` and ``hand_pose_kernel``, without their allocations."""
        q = self.q
        if self.use_kernel and self.chain is not None and q.shape == self._nq:
            self.q = q = np.ascontiguousarray(q)
            chain_pass_pose(self.chain, q, self._p, self._R, self._J, self._R_w,
                            self._pose_buf)
            self.p, self.R, self.J = self._p, self._R, self._J
            self.pose_now = self._pose_buf
            self.kin_fast = True
            return
        self.kin_fast = False
        if self.jac_v is not None:
            self.p, self.R, self.J = self.jac_v(q)
            if self.use_kernel:
                self.pose_now = self._pose_buf
                hand_pose_kernel(self.p, self.R, self.pose_now)
            else:
                self.pose_now = np.concatenate([self.p, quat_from_matrix(self.R)])
        else:
            self.pose_now = normalize_pose(self.model.fk(q))
            self.J = np.asarray(self.model.jacobian(q))

    def predict(self, j: int, tau: float, lambda_max: float) -> None:
        """``target`` = GMR(tau) (+ delta_lambda) + delta, in the root frame.

        On the precomputed tau grid (with its ``Sigma^-1`` when delta_lambda is on) one
        compiled call (:func:`~tpc_hw.control.predict_kernel.predict_kernel`) writes the
        preallocated target; otherwise :meth:`predict_reference` (the same numbers to rounding).
        """
        if (
            self.use_kernel
            and self.table is not None
            and (self.dl is None or self.sigma_inv is not None)
            and self.R is not None
            and (self.ref is None or self.ref.R is not None)
        ):
            ref = self.ref
            ref_pose, ref_R = (ref.pose_now, ref.R) if ref is not None else self._no_ref
            si = self.sigma_inv[j] if self.sigma_inv is not None else self._no_ref[1]
            st = predict_kernel(
                self.pose_now, self.table[0][j], si, self.dl is not None, self.delta,
                float(lambda_max), ref is not None, ref_pose, ref_R, self.hemi, self._work,
                self._target_buf,
            )
            if st != PREDICT_OK:
                raise TpcHwError("pose or GMR prediction contains NaN or inf")
            self.target = self._target_buf
            return
        self.predict_reference(j, tau, lambda_max)

    def predict_reference(self, j: int, tau: float, lambda_max: float) -> None:
        """The numpy reference of :meth:`predict` (every case: per-cycle GMR, an injected
        ``delta_lambda``, a model without ``fk_jacobian``)."""
        sigma_inv = None
        if self.table is not None:
            mu, sigma = self.table[0][j], self.table[1][j]
            if self.sigma_inv is not None:
                sigma_inv = self.sigma_inv[j]
        else:
            mu, sigma = self.policy.predict(min(tau, float(self.policy.duration_s)))
            mu = np.asarray(mu, dtype=float)
        if self.ref is not None:  # the policy lives in the other hand's measured frame
            mu, sigma, sigma_inv = _to_root(mu, sigma, sigma_inv, self.ref, self.hemi)
        self.pose_now = align_quat(self.pose_now, mu)
        zhat = mu
        if self.dl is not None:
            # Delta (eq 2.4) is measured on the pose without the accumulated correction, which
            # the arm already carries: otherwise delta would be counted twice, inside
            # delta_lambda and added below.
            uncorrected = pose_add(self.pose_now, -self.delta)
            if sigma_inv is not None:
                zhat = mu + _delta_lambda_inv(mu, sigma_inv, uncorrected, lambda_max)
            else:
                zhat = mu + self.dl(mu, np.asarray(sigma), uncorrected, lambda_max)
        self.target = pose_add(zhat, self.delta)

    def add_correction(self, eps: np.ndarray) -> None:
        """``delta += eps``, ``target += eps`` (quaternion renormalised), in place."""
        self.got = True
        if self.use_kernel and self.target is self._target_buf and np.shape(eps) == (7,):
            e = np.asarray(eps, dtype=float)
            self.delta += e
            pose_add_into(self.target, e, self._work[0], self.target)
            return
        self.delta = self.delta + eps
        self.target = pose_add(self.target, eps)

    def clamp_add(self, eps: np.ndarray) -> np.ndarray:
        """``SafetySupervisor.clamp_correction`` then :meth:`add_correction` of a float64
        C-order (7,) ``eps`` on the kernel path's target, in one compiled call
        (:func:`~tpc_hw.control.predict_kernel.correction_add_kernel`, the same operations);
        the clamped ``delta_eps`` (a new array), counted as the supervisor counts it."""
        c = self.safety.config
        out = np.empty(7)
        st = correction_add_kernel(eps, c.max_correction_m, c.max_correction_quat, self.delta,
                                   self.target, self._work[0], out)
        if st:
            self.safety.counts["bad_correction" if st == CORRECTION_BAD
                               else "correction_clamp"] += 1
        self.got = True
        return out

    def _stop_arm(self) -> None:
        with contextlib.suppress(DeviceError):
            self.arm.stop()


def _to_root(
    mu: np.ndarray, sigma: np.ndarray, sigma_inv: np.ndarray | None, ref: _Lane,
    hemi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A prediction made in the frame of hand ``ref`` brought to the root frame with that
    hand's measured pose: ``mu' = (R p + t, q_F * q)``, ``Sigma' = J Sigma J^T`` with
    ``J = blockdiag(R, L(q_F))`` orthogonal, so ``Sigma'^-1 = J Sigma^-1 J^T``
    (:func:`tpc_hw.policy.frames.prediction_to_root`, here without its input checks). When
    ``sigma_inv`` is given, the returned Sigma is the untransformed one (unused then).

    ``hemi`` (4,), updated: the last cycle's root-frame mean quaternion; ``mu'`` is put in its
    hemisphere (``qw >= 0`` on the first cycle, ``hemi`` all zero). The accumulated correction's
    quaternion part was added in that hemisphere: a mean that flipped sign when ``q_F * q``
    crosses ``qw = 0`` would turn the correction around (``-q + d`` is the rotation of
    ``q - d``; measured in the lab: the target jumped ~110 deg from the hand)."""
    f = ref.pose_now
    R = ref.R if ref.R is not None else _rotation(f[3:])
    L = _quat_left(f[3:])
    J = np.zeros((7, 7))
    J[:3, :3] = R
    J[3:, 3:] = L
    out = np.empty(7)
    out[:3] = R @ mu[:3] + f[:3]
    out[3:] = L @ mu[3:]
    # with Sigma^-1 of the grid, delta_lambda needs only it: Sigma itself is not transformed
    si = J @ sigma_inv @ J.T if sigma_inv is not None else None
    s = J @ sigma @ J.T if si is None else sigma
    first = not hemi.any()
    if (out[3] < 0.0) if first else (float(out[3:] @ hemi) < 0.0):
        flip = _FLIP
        out = out * flip
        s = s * _FLIP2
        si = si * _FLIP2 if si is not None else None
    hemi[:] = out[3:]
    return out, s, si


_FLIP = np.r_[np.ones(3), -np.ones(4)]
_FLIP2 = np.outer(_FLIP, _FLIP)


def _quat_left(q: np.ndarray) -> np.ndarray:
    """4x4 L(q) with q * p = L(q) p (Hamilton, wxyz; as ``frames.quat_left_matrix``)."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def _rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the unit quaternion ``q`` wxyz (written out: once per cycle)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _dataset_hemisphere(dataset: Any) -> np.ndarray | None:
    pts = getattr(dataset, "points", None)
    if pts is None:
        return None
    from tpc_hw.policy.dataset import mean_quaternion

    return np.asarray(mean_quaternion(np.asarray(pts)[:, 4:]), dtype=float)


class MultiArmLoop:
    """Algorithm 1 of 002 on any number of arms at once, under one schedule.

    Every cycle reads every arm, then predicts, corrects, solves IK, smooths, limits and
    commands each arm with its own policy, IK, smoother and safety (:class:`ArmTask`); all arms
    share one tau (one task). A correction source belongs to the arm it is mounted on. One
    task, one fate: a stale or failed device, a policy error or an operator pause on any arm
    holds every arm, and motion restarts (from each arm's measured state) only when every
    device is fresh again; an e-stop, from any thread or of any arm's safety, stops every arm
    and ends the execution. The hand-speed cap while touched applies to every arm when the
    teacher touches any of them (the teacher is in the shared workspace). Stage times of a
    cycle add up the arms.
    """

    def __init__(
        self,
        tasks: Sequence[ArmTask],
        *,
        clock: Clock | None = None,
        config: LoopConfig | None = None,
    ) -> None:
        if not tasks:
            raise ValueError("a loop needs at least one arm")
        first = tasks[0].arm
        self.clock: Clock = clock or getattr(first, "clock", None) or MonotonicClock()
        self.config = config or LoopConfig()
        self.dt_s = 1.0 / self.config.rate_hz
        self.period_ns = round(1e9 / self.config.rate_hz)
        for t in tasks:
            _check_clock(self.clock, t.arm, *t.sources, *((t.ft,) if t.ft is not None else ()))
        self.lanes = [_Lane(t, self.dt_s, self.config) for t in tasks]
        by_name: dict[str, _Lane] = {}
        for lane in self.lanes:
            if lane.name in by_name:
                raise ConfigError(f"arm {lane.name!r} appears twice in one loop")
            by_name[lane.name] = lane
        for lane in self.lanes:
            rel = lane.task.relative_to
            if rel is None:
                continue
            if rel == lane.name or rel not in by_name:
                others = ", ".join(n for n in by_name if n != lane.name) or "none"
                raise ConfigError(
                    f"arm {lane.name!r}: relative_to {rel!r} must name another arm of the loop "
                    f"(have: {others})"
                )
            lane.ref = by_name[rel]
        self.scheduler: CycleScheduler | None = None
        self.stage_cpu_time = False
        """Also record each stage's CPU time (``LoopStats.stage_cpu_ns``; profiling, ~1 us per
        stage and cycle)."""
        self._paused = threading.Event()
        self._pause_reason = ""
        self.on_event: list[LoopEventFn] = []
        """Observers of the loop's streams (see the module docstring)."""

    def _emit(self, event: str, t_ns: int, arm: str, **fields: Any) -> None:
        for fn in self.on_event:
            try:
                fn(event, t_ns, arm, fields)
            except Exception:  # an observer (recorder, view) never stops the arm's loop
                log.exception("loop observer failed on %s", event)

    # -- public ------------------------------------------------------------------------------------
    @property
    def arm_names(self) -> tuple[str, ...]:
        return tuple(lane.name for lane in self.lanes)

    def supervisor(self, arm: str) -> SafetySupervisor:
        """The safety supervisor of arm ``arm`` (its own limits; an e-stop of it stops all)."""
        for lane in self.lanes:
            if lane.name == arm:
                return lane.safety
        raise KeyError(f"no arm {arm!r} in this loop (have: {', '.join(self.arm_names)})")

    def measured_pose(self, arm: str) -> np.ndarray:
        """Hand pose (7,) of arm ``arm`` from its joints measured this cycle (root frame): what
        a correction source of another arm may look at (e.g. the basket in the other hand)."""
        for lane in self.lanes:
            if lane.name == arm:
                return lane.pose_now.copy()
        raise KeyError(f"no arm {arm!r} in this loop (have: {', '.join(self.arm_names)})")

    def estop(self, reason: str = "e-stop") -> None:
        """Stop every arm now and end the running execution. Any thread."""
        for lane in self.lanes:
            lane.safety.estop(reason)

    def pause(self, reason: str = "operator pause") -> None:
        """Hold every arm still from the next cycle until :meth:`resume`. Any thread."""
        self._pause_reason = reason
        self._paused.set()

    def resume(self) -> None:
        """End an operator pause; the smoothers restart from the measured state. Any thread."""
        self._paused.clear()

    def run(self, datasets: Mapping[str, Any] | None = None, *, adapt: bool = True
            ) -> MultiArmResult:
        """Run one execution of every arm; with ``datasets`` (by arm name), adapt those arms'
        policies (a relative arm's execution is re-expressed in its reference hand's frame)."""
        results, stats, aborted = self._execute()
        out = MultiArmResult({lane.name: r for lane, r in zip(self.lanes, results, strict=True)},
                             stats, aborted)
        for lane, res in zip(self.lanes, results, strict=True):
            ds = (datasets or {}).get(lane.name)
            if ds is not None and adapt:
                self._maybe_adapt(lane, ds, res)
        return out

    # -- the cycle ---------------------------------------------------------------------------------
    def _execute(self) -> tuple[list[LoopResult], LoopStats, str | None]:
        cfg = self.config
        lanes = self.lanes
        follows_mean = cfg.follows_mean
        duration = max(float(lane.policy.duration_s) for lane in lanes)
        n_taus = int(math.floor(duration / self.dt_s + 1e-9)) + 1
        settle_cycles = int(round(cfg.settle_s / self.dt_s))
        max_cycles = (
            n_taus + settle_cycles + int((cfg.max_pause_s + cfg.hold_timeout_s) / self.dt_s) + 2
        )
        taus = np.arange(n_taus) * self.dt_s
        n = len(lanes)
        poses = np.full((n, n_taus, 7), np.nan)
        frames = np.full((n, n_taus, 7), np.nan)
        deltas = np.zeros((n, n_taus, 7))
        corrected = np.zeros((n, n_taus), dtype=bool)
        end_rows = np.full((3, n, 7), np.nan)  # last pose, delta, frame when the motion ended
        for lane in lanes:
            lane.prepare(taus, duration, follows_mean, cfg)
        # the fused calls run arm by arm (kinematics and prediction together): the numbers of
        # the separate order (every pass, then every prediction) only when every arm takes
        # them, each reference hand first
        for i, lane in enumerate(lanes):
            lane.fused = lane.fusable(lanes[:i])
        fused = all(lane.fused for lane in lanes)
        if not fused:
            for lane in lanes:
                lane.fused = False
        sched = CycleScheduler(
            self.clock, cfg.rate_hz, STAGES, max_cycles, freeze_s=cfg.freeze_s or None,
            stage_cpu=self.stage_cpu_time,
        )
        self.scheduler = sched
        safeties = [lane.safety for lane in lanes]
        for lane in lanes:
            lane.channel.need_reset = True
            lane.activated_here = lane.arm.state is not State.ACTIVE
        tau_i = 0
        settle = 0
        paused_cycles = 0
        aborted: str | None = None
        held_paused: bool | None = None  # the kind of the current hold: pause or fault
        # a stage ends by its stamp (cheaper than sched.mark()); its CPU stamp is
        # the thread's CPU time when profiling, else int() (0, nothing read)
        st, ct, pc = sched.stamps, sched.cpu_stamps, time.perf_counter_ns
        tt = time.thread_time_ns if sched.stage_cpu else int
        lambda_max = cfg.lambda_max
        dt_s = self.dt_s
        emit = self._emit if self.on_event else None
        tau = 0.0
        try:
            for lane in lanes:
                if lane.activated_here:
                    lane.arm.activate()
            with sched.running(cfg.realtime_priority):
                while not sched.exhausted:
                    now = sched.wait()
                    if sched.frozen:  # the loop itself was stopped: restart from measured
                        for lane in lanes:
                            lane.channel.invalidate()
                    stopped = None
                    for s in safeties:
                        if s.estopped:
                            stopped = s
                            break
                    if stopped is not None:
                        aborted = f"e-stop: {stopped.estop_reason}"
                        for s in safeties:  # one task: every arm stops
                            if not s.estopped:
                                s.estop(stopped.estop_reason)
                        for lane in lanes:
                            lane.channel.stop()
                        break
                    fault: str | None = None
                    if self._paused.is_set():
                        fault = f"paused: {self._pause_reason}"
                    # 1. read (every arm, also while paused)
                    for lane in lanes:
                        try:
                            lane.state = lane.arm.read_latest(cfg.max_age_s)
                            lane.q = np.ascontiguousarray(lane.state.q, dtype=float)
                            # plain floats: cheaper than a numpy reduction per cycle
                            if fault is None and not all(map(math.isfinite, lane.q.tolist())):
                                fault = f"{lane.name}: non-finite joint state"
                        except DeviceError as exc:
                            if fault is None:
                                fault = f"{lane.name}: {exc}"
                    st[1] = pc()  # read ends
                    ct[1] = tt()
                    touching = False
                    if fault is None:
                        # 2. predict: measured poses of every hand first (a relative policy
                        # is placed on its reference hand's measured pose of this cycle)
                        j = tau_i if tau_i < n_taus else n_taus
                        tau = tau_i * self.dt_s if tau_i < n_taus else duration
                        try:
                            if fused:  # kinematics and prediction in one call per arm
                                for lane in lanes:
                                    if (lane.fused and lane.q.shape == lane._nq
                                            and (lane.ref is None or lane.ref.kin_fast)):
                                        if not lane.front(j, lambda_max):
                                            raise TpcHwError(
                                                "pose or GMR prediction contains NaN or inf")
                                    else:  # this cycle the separate calls (same numbers)
                                        lane.kinematics()
                                        lane.predict(j, tau, lambda_max)
                            else:
                                for lane in lanes:
                                    lane.kinematics()
                                for lane in lanes:
                                    lane.predict(j, tau, lambda_max)
                        except (TpcHwError, ValueError, np.linalg.LinAlgError) as exc:
                            fault = f"policy: {exc}"
                        st[2] = pc()  # predict ends
                        ct[2] = tt()
                        # 3. correct: each source corrects the arm it is mounted on
                        for lane in lanes if fault is None else ():
                            lane.got = False
                            lane_touching = False
                            for src in lane.sources:
                                try:
                                    eps = src.correction(now, lane.q, lane.target)
                                    lane_touching = lane_touching or bool(src.touching)
                                except DeviceError as exc:
                                    fault = f"{_source_name(src)}: {exc}"
                                    break
                                if eps is not None:
                                    if (lane.use_kernel and lane.target is lane._target_buf
                                            and type(eps) is np.ndarray and eps.shape == _S7
                                            and eps.dtype == _F8 and eps.flags.c_contiguous):
                                        eps = lane.clamp_add(eps)  # one compiled call
                                    else:
                                        eps, _ = lane.safety.clamp_correction(eps)
                                        lane.add_correction(eps)
                                    if emit:
                                        emit("correction", now, lane.name, tau=tau,
                                             source=_source_name(src), delta_eps=eps)
                            lane.touching = lane_touching
                            if fault is not None:
                                break
                            touching = touching or lane_touching
                        # the force/torque guard: an unexpected wrench holds every arm
                        for lane in lanes if fault is None else ():
                            if lane.ft is not None:
                                fault = lane.check_ft(touching, cfg.max_age_s)
                                if fault is not None:
                                    break
                        st[3] = pc()  # correct ends
                        ct[3] = tt()
                    if fault is not None:
                        paused = fault.startswith("paused:")
                        # a pause and a fault are timed apart: a stale read right after a long
                        # pause starts its own hold_timeout_s, it does not inherit the pause's
                        restart = held_paused is not None and held_paused != paused
                        held_paused = paused
                        if emit and (restart or not safeties[0].holding):
                            emit("hold", now, "", reason=fault, released=False)
                        for lane in lanes:  # one task: every arm holds
                            lane.channel.hold(fault, now, restart=restart)
                        limit_s = cfg.max_pause_s if paused else cfg.hold_timeout_s
                        if safeties[0].held_s(now) >= limit_s:
                            aborted = f"held {limit_s:g} s: {fault}"
                            sched.end_cycle()
                            break
                        sched.end_cycle()
                        continue
                    held_paused = None
                    if emit and safeties[0].hold_reason is not None:
                        emit("hold", now, "", reason=safeties[0].hold_reason, released=True)
                    # motion restarts only from the measured state (after a hold or a freeze)
                    for lane in lanes:
                        if lane.channel.need_reset:
                            lane.channel.resume(lane.q, np.asarray(lane.state.dq, dtype=float),
                                                now)
                    # 4. IK
                    for lane in lanes:
                        lane.ik_fused = False
                        if (lane.fused and lane.kin_fast and lane.target is lane._target_buf
                                and lane.ik.use_kernel):
                            # the IK step and the smoother's target clip in one call
                            sm = lane.smoother
                            e = np.empty(6)
                            if ik_clip_kernel(lane.q, lane._buf, dt_s, lane.ik._params,
                                              lane.ik_C, lane._dq_ik_buf, e, sm._vmax,
                                              sm._vt) == IK_OK:
                                ik = lane.ik
                                ik.last_error = e
                                ik.last_clamped = NO_CLAMP
                                ik.last_coupled = NO_CLAMP
                                lane.dq_ik = lane._dq_ik_buf
                                lane.ik_fused = True
                                continue
                            # a limit is near (or bad input): velocity_at's reference decides
                            dq_ik = lane.ik_kin(lane.q, lane.p, lane.R, lane.J, lane.target,
                                                dt_s)
                        elif (lane.kin_fast and lane.ik_into is not None
                                and lane.target is lane._target_buf):
                            # the lane's own buffers: the IK's packed compiled step
                            dq_ik = lane.ik_into(lane.q, lane._p, lane._R, lane._J, lane.target,
                                                 dt_s, lane._dq_ik_buf)
                        elif lane.ik_kin is not None and lane.jac_v is not None:
                            dq_ik = lane.ik_kin(lane.q, lane.p, lane.R, lane.J, lane.target,
                                                dt_s)
                        else:
                            dq_ik = lane.ik.velocity(lane.q, lane.target, self.dt_s)
                        # (the lane's buffer back from velocity_into is finite: checked there)
                        if dq_ik is not lane._dq_ik_buf:
                            dq_ik = np.asarray(dq_ik, dtype=float)
                            if not all(map(math.isfinite, dq_ik.tolist())):  # decelerate instead
                                lane.safety.counts["ik_non_finite"] += 1
                                dq_ik = np.zeros_like(lane.q)
                        lane.dq_ik = dq_ik
                    st[4] = pc()  # ik ends
                    ct[4] = tt()
                    # 5. ruckig
                    for lane in lanes:
                        if lane.ik_fused:  # the target is clipped into ruckig's input buffer
                            lane.dq_s = lane.smoother.velocity_step_clipped()
                        else:
                            lane.dq_s = lane.smoother.velocity_step(lane.dq_ik)
                    st[5] = pc()  # smooth ends
                    ct[5] = tt()
                    # 6. safety
                    for lane in lanes:
                        ch = lane.channel
                        if lane.kin_fast:  # the lane's own float64 C-order buffers
                            cmd = lane.safety.limit_loop(lane.q, lane.dq_s, ch.dq_prev,
                                                         ch.ddq_prev, touching, lane._Jv)
                        else:
                            cmd = lane.safety.limit(lane.q, lane.dq_s, ch.dq_prev, ch.ddq_prev,
                                                    touching=touching, jacobian_v=lane.J[:3])
                        if cmd.changed:
                            lane.smoother.resync(lane.q, cmd.dq, cmd.ddq)
                        lane.cmd = cmd
                    st[6] = pc()  # safety ends
                    ct[6] = tt()
                    # 7. command (not if this cycle was frozen after its read: stale state)
                    if sched.overdue():
                        for lane in lanes:
                            lane.channel.invalidate()
                    else:
                        for lane in lanes:
                            lane.channel.send(lane.cmd.dq, lane.cmd.ddq, now)
                    st[7] = pc()  # command ends
                    ct[7] = tt()
                    # 8. record (one row per tau; a pause overwrites the row of its tau;
                    # holding the final pose: corrections made now belong to the last tau,
                    # and the step they make is carried into the approach after the run)
                    row = tau_i if tau_i < n_taus else n_taus - 1
                    for i, lane in enumerate(lanes):
                        poses[i, row] = lane.pose_now
                        deltas[i, row] = lane.delta
                        if lane.got:
                            corrected[i, row] = True
                        if lane.ref is not None:
                            frames[i, row] = lane.ref.pose_now
                        if emit:
                            emit("prediction", now, lane.name, tau=tau,
                                 mean=_mean_now(lane, j, tau), target=lane.target)
                            emit("delta", now, lane.name, tau=tau, delta=lane.delta)
                    if tau_i < n_taus:
                        if (
                            cfg.pause_while_correcting
                            and touching
                            and paused_cycles * self.dt_s < cfg.max_pause_s
                        ):
                            paused_cycles += 1
                        else:
                            tau_i += 1
                            if tau_i == n_taus:  # the motion's end, before the final hold
                                end_rows[0] = poses[:, -1]
                                end_rows[1] = deltas[:, -1]
                                end_rows[2] = frames[:, -1]
                    else:
                        settle += 1
                    st[8] = pc()  # record ends
                    ct[8] = tt()
                    sched.end_cycle()
                    if tau_i >= n_taus and settle >= settle_cycles:
                        break
                else:
                    aborted = f"cycle budget of {max_cycles} exhausted (pauses and holds too long)"
        finally:
            for lane in lanes:
                lane.channel.stop()
            for lane in lanes:
                if lane.activated_here:
                    with contextlib.suppress(DeviceError):
                        lane.arm.deactivate()
        n_rec = tau_i if tau_i < n_taus else n_taus
        if tau_i >= n_taus and settle > 0 and cfg.final_blend_s > 0.0 and aborted is None:
            for i, lane in enumerate(lanes):  # the final hold's record (control/final_hold.py)
                if corrected[i].any():  # an arm nobody corrected keeps delta = 0
                    deltas[i, -1] = realised_end_delta(deltas[i, -1], lane.target, lane.pose_now)
                blend_final_hold(taus, poses[i], end_rows[0, i], cfg.final_blend_s,
                                 deltas[i], end_rows[1, i])
                if lane.ref is not None:
                    blend_final_hold(taus, frames[i], end_rows[2, i], cfg.final_blend_s)
        stats = sched.stats()
        results = []
        for i, lane in enumerate(lanes):
            res = LoopResult(
                taus=taus[:n_rec].copy(),
                poses=poses[i, :n_rec].copy(),
                deltas=deltas[i, :n_rec].copy(),
                corrected=corrected[i, :n_rec].copy(),
                followed_mean=follows_mean,
                stats=stats,
                holds=list(lane.safety.holds),
                aborted=aborted,
                safety_counts=dict(lane.safety.counts),
                technique=lane.technique,
                arm=lane.name,
                relative_to=lane.ref.name if lane.ref is not None else None,
                frame_poses=frames[i, :n_rec].copy() if lane.ref is not None else None,
            )
            results.append(res)
        return results, stats, aborted

    def _maybe_adapt(self, lane: _Lane, dataset: Any, result: LoopResult) -> None:
        if result.aborted is not None:
            result.note = "execution aborted: policy not adapted"
        elif self.config.mode == "refine" and not result.corrected.any():
            result.note = "no correction received: nothing to refine, policy unchanged"
        else:
            result.policy, result.dataset = self._adapt(lane, dataset, result)

    def _adapt(self, lane: _Lane, dataset: Any, result: LoopResult) -> tuple[Any, Any]:
        from tpc_hw.policy import tpc

        ex = result.execution
        if lane.ref is not None:
            ex = result.relative_execution(_dataset_hemisphere(dataset))
        if self.config.mode == "reuse":
            return tpc.reuse(lane.policy, dataset, ex)
        return tpc.refine(lane.policy, dataset, ex, scheme=self.config.refine_scheme)


class TpcLoop(MultiArmLoop):
    """Algorithm 1 of 002 on one :class:`~tpc_hw.interfaces.ArmJoints` device.

    ``model``: kinematics (``fk``, ``jacobian``; ``tpc_hw.robot.kinematics.ArmModel``).
    ``ik``: ``velocity(q, target_pose, dt) -> dq`` (``tpc_hw.robot.ik.IkController``).
    ``sources``: correction sources polled every cycle. ``clock``: the loop clock (the rig's;
    must be the devices' clock). ``delta_lambda``: override of ``tpc.delta_lambda`` (tests).
    ``technique``: source label of the corrected rows (default from the sources: skin or
    touchpad correction). Several arms at once: :class:`MultiArmLoop`.
    """

    def __init__(
        self,
        arm: ArmJoints,
        policy: PolicyLike,
        *,
        model: ModelLike,
        ik: IkLike,
        sources: Sequence[CorrectionSource] = (),
        clock: Clock | None = None,
        config: LoopConfig | None = None,
        safety: SafetyConfig | None = None,
        delta_lambda: DeltaLambda | None = None,
        technique: str | None = None,
        ft: Any = None,
        ft_guard: FtGuard | None = None,
        ft_load: Any = None,
    ) -> None:
        task = ArmTask(arm, policy, model, ik, sources, safety, delta_lambda, technique,
                       ft=ft, ft_guard=ft_guard, ft_load=ft_load)
        super().__init__([task], clock=clock, config=config)
        lane = self.lanes[0]
        self.arm = arm
        self.policy = policy
        self.model = model
        self.ik = ik
        self.safety = lane.safety
        self.smoother = lane.smoother
        self.channel = lane.channel
        self.technique = lane.technique

    @property
    def sources(self) -> list[CorrectionSource]:
        """The correction sources polled every cycle (assignable before :meth:`run`)."""
        return self.lanes[0].sources

    @sources.setter
    def sources(self, value: Sequence[CorrectionSource]) -> None:
        self.lanes[0].sources = list(value)

    def run(self, dataset: Any = None, *, adapt: bool = True) -> LoopResult:  # type: ignore[override]
        """Run one execution; with ``dataset`` (and ``adapt``), also refine or reuse."""
        results, _, _ = self._execute()
        result = results[0]
        if dataset is not None and adapt:
            self._maybe_adapt(self.lanes[0], dataset, result)
        return result


def _delta_lambda_inv(
    mu: np.ndarray, sigma_inv: np.ndarray, z: np.ndarray, lambda_max: float
) -> np.ndarray:
    """``tpc.delta_lambda`` (002 eq 2.4, 2.5) from a precomputed ``Sigma^-1`` (7, 7)."""
    d = z - mu
    if float(z[3:] @ mu[3:]) < 0.0:  # z's quaternion in mu's hemisphere
        d[3:] = -z[3:] - mu[3:]
    lam2 = float(d @ sigma_inv @ d)
    if not math.isfinite(lam2):
        raise TpcHwError("pose or GMR prediction contains NaN or inf")
    lam = math.sqrt(max(lam2, 0.0))
    return d if lam <= lambda_max else d * (lambda_max / lam)


def _mean_now(lane: _Lane, j: int, tau: float) -> np.ndarray:
    """The GMR mean of this cycle in the root frame, for observers (not on the loop's path)."""
    if lane.table is not None:
        mu, sigma = lane.table[0][j], lane.table[1][j]
    else:
        mu, sigma = lane.policy.predict(min(tau, float(lane.policy.duration_s)))
    mu = np.asarray(mu, dtype=float)
    if lane.ref is not None:
        mu = _to_root(mu, np.asarray(sigma, dtype=float), None, lane.ref, lane.hemi.copy())[0]
    return mu


def _source_name(src: object) -> str:
    dev = source_device(src)
    return str(getattr(dev, "name", None) or type(src).__name__)


def _check_clock(clock: Clock, *users: object) -> None:
    """The loop and every device must share one clock when either is simulated."""
    for u in users:
        dev = source_device(u) or u
        dc = getattr(dev, "clock", None)
        if dc is None or dc is clock:
            continue
        if getattr(dc, "simulated", False) or getattr(clock, "simulated", False):
            raise ConfigError(
                f"{getattr(dev, 'name', dev)!s} runs on another clock than the loop; with a "
                "simulated clock every device and the loop must share one (RigSession does)"
            )
