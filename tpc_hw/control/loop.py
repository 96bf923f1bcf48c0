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

Timing: each cycle records the wake-up lateness (jitter) on the loop clock, the compute time
and per-stage times on the host's ``perf_counter_ns`` (also with the simulated clock), and
counts missed deadlines (compute ended after the next deadline; late ticks are skipped, the
schedule stays absolute). With :class:`~tpc_hw.clock.SimClock` the loop runs as fast as the
computation allows and is deterministic.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tpc_hw.clock import Clock, MonotonicClock
from tpc_hw.control.poses import align_quat, normalize_pose, pose_add, quat_from_matrix
from tpc_hw.control.safety import HoldEvent, SafetyConfig, SafetySupervisor
from tpc_hw.control.scheduler import ArmChannel, CycleScheduler, LoopStats
from tpc_hw.control.settings import LoopConfig
from tpc_hw.control.smoothing import JointSmoother
from tpc_hw.control.sources import CorrectionSource, source_device, sources_technique
from tpc_hw.errors import ConfigError, DeviceError, TpcHwError
from tpc_hw.interfaces import ArmJoints, State
from tpc_hw.robot.models import check_one_limits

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


class TpcLoop:
    """Algorithm 1 of 002 on an :class:`~tpc_hw.interfaces.ArmJoints` device.

    ``model``: kinematics (``fk``, ``jacobian``; ``tpc_hw.robot.kinematics.ArmModel``).
    ``ik``: ``velocity(q, target_pose, dt) -> dq`` (``tpc_hw.robot.ik.IkController``).
    ``sources``: correction sources polled every cycle. ``clock``: the loop clock (the rig's;
    must be the devices' clock). ``delta_lambda``: override of ``tpc.delta_lambda`` (tests).
    ``technique``: source label of the corrected rows (default from the sources: skin or
    touchpad correction).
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
    ) -> None:
        self.arm = arm
        self.policy = policy
        self.model = model
        self.ik = ik
        self.sources = list(sources)
        self.clock: Clock = clock or getattr(arm, "clock", None) or MonotonicClock()
        self.config = config or LoopConfig()
        self.dt_s = 1.0 / self.config.rate_hz
        _check_clock(self.clock, arm, *getattr(self, "sources", ()))
        self.period_ns = round(1e9 / self.config.rate_hz)
        limits = arm.limits
        check_one_limits(arm, model, ik)  # IK, safety and smoother: the arm's own limits
        self.safety = SafetySupervisor(limits, self.dt_s, safety, stop=self._stop_arm)
        self.smoother = JointSmoother(limits, self.dt_s, scale=self.config.smoothing_scale)
        self._delta_lambda = delta_lambda
        self._jac_v = getattr(model, "fk_jacobian", None)
        # one kinematics pass per cycle: the IK reuses the loop's placement and Jacobian
        self._ik_kin = getattr(ik, "velocity_at", None)
        self.channel = ArmChannel(arm, self.smoother, self.safety)
        self.scheduler: CycleScheduler | None = None
        self._paused = threading.Event()
        self._pause_reason = ""
        if technique is None:
            technique = sources_technique(self.sources)
        self.technique = technique

    # -- public ------------------------------------------------------------------------------------
    def estop(self, reason: str = "e-stop") -> None:
        """Stop the arm now and end the running execution. Any thread."""
        self.safety.estop(reason)

    def pause(self, reason: str = "operator pause") -> None:
        """Hold the arm still from the next cycle until :meth:`resume`. Any thread."""
        self._pause_reason = reason
        self._paused.set()

    def resume(self) -> None:
        """End an operator pause; the smoother restarts from the measured state. Any thread."""
        self._paused.clear()

    def run(self, dataset: Any = None, *, adapt: bool = True) -> LoopResult:
        """Run one execution; with ``dataset`` (and ``adapt``), also refine or reuse."""
        cfg = self.config
        follows_mean = cfg.follows_mean
        dl = None
        if not follows_mean:
            dl = self._delta_lambda or _default_delta_lambda()
        duration = float(self.policy.duration_s)
        n_taus = int(math.floor(duration / self.dt_s + 1e-9)) + 1
        settle_cycles = int(round(cfg.settle_s / self.dt_s))
        max_cycles = (
            n_taus + settle_cycles + int((cfg.max_pause_s + cfg.hold_timeout_s) / self.dt_s) + 2
        )
        taus = np.arange(n_taus) * self.dt_s
        poses = np.full((n_taus, 7), np.nan)
        deltas = np.zeros((n_taus, 7))
        corrected = np.zeros(n_taus, dtype=bool)
        table: tuple[np.ndarray, np.ndarray] | None = None
        if cfg.precompute_gmr:  # GMR depends on tau only, and the tau grid is known
            try:
                mus, sigmas = self.policy.predict_batch(np.append(taus, duration))
                table = (np.asarray(mus, dtype=float), np.asarray(sigmas, dtype=float))
            except (TpcHwError, ValueError, np.linalg.LinAlgError):
                table = None  # per cycle then: the failing tau holds the arm with its reason
        sigma_inv: np.ndarray | None = None
        if table is not None and dl is not None and self._delta_lambda is None:
            # lambda^2 = Delta^T Sigma^-1 Delta (002 eq 2.5) with Sigma^-1 of the grid taken
            # once: the 7x7 solve of tpc.delta_lambda leaves the cycle
            with np.errstate(all="ignore"):
                try:
                    sigma_inv = np.linalg.inv(table[1])
                except np.linalg.LinAlgError:
                    sigma_inv = None  # a singular Sigma: tpc.delta_lambda reports it per cycle
            if sigma_inv is not None and not np.isfinite(sigma_inv).all():
                sigma_inv = None
        sched = CycleScheduler(
            self.clock, cfg.rate_hz, STAGES, max_cycles, freeze_s=cfg.freeze_s or None
        )
        self.scheduler = sched
        ch = self.channel
        ch.need_reset = True
        arm_name = ch.name
        activated_here = self.arm.state is not State.ACTIVE
        if activated_here:
            self.arm.activate()
        delta = np.zeros(7)
        tau_i = 0
        settle = 0
        paused_cycles = 0
        aborted: str | None = None
        mark = sched.mark
        try:
            with sched.running(cfg.realtime_priority):
                while not sched.exhausted:
                    now = sched.wait()
                    if sched.frozen:  # the loop itself was stopped: restart from measured
                        ch.invalidate()
                    if self.safety.estopped:
                        aborted = f"e-stop: {self.safety.estop_reason}"
                        ch.stop()
                        break
                    fault: str | None = None
                    if self._paused.is_set():
                        fault = f"paused: {self._pause_reason}"
                    # 1. read
                    try:
                        state = self.arm.read_latest(cfg.max_age_s)  # also while paused
                        q = np.asarray(state.q, dtype=float)
                        if not np.isfinite(q).all():
                            fault = f"{arm_name}: non-finite joint state"
                    except DeviceError as exc:
                        fault = f"{arm_name}: {exc}"
                    mark()
                    if fault is None:
                        # 2. predict
                        try:
                            if table is not None:
                                j = tau_i if tau_i < n_taus else n_taus
                                mu, sigma = table[0][j], table[1][j]
                            else:
                                tau = tau_i * self.dt_s if tau_i < n_taus else duration
                                mu, sigma = self.policy.predict(min(tau, duration))
                                mu = np.asarray(mu, dtype=float)
                            if self._jac_v is not None:
                                p, R, J = self._jac_v(q)
                                pose_now = np.concatenate([p, quat_from_matrix(R)])
                            else:
                                pose_now = normalize_pose(self.model.fk(q))
                                J = np.asarray(self.model.jacobian(q))
                            pose_now = align_quat(pose_now, mu)
                            zhat = mu
                            if dl is not None:
                                # Delta (eq 2.4) is measured on the pose without the accumulated
                                # correction, which the arm already carries: otherwise delta
                                # would be counted twice, inside delta_lambda and added below.
                                uncorrected = pose_add(pose_now, -delta)
                                if sigma_inv is not None:
                                    zhat = mu + _delta_lambda_inv(
                                        mu, sigma_inv[j], uncorrected, cfg.lambda_max
                                    )
                                else:
                                    zhat = mu + dl(mu, np.asarray(sigma), uncorrected,
                                                   cfg.lambda_max)
                            target = pose_add(zhat, delta)
                        except (TpcHwError, ValueError, np.linalg.LinAlgError) as exc:
                            fault = f"policy: {exc}"
                        mark()
                        # 3. correct
                        touching = False
                        got = False
                        for src in self.sources if fault is None else ():
                            try:
                                eps = src.correction(now, q, target)
                                touching = touching or bool(src.touching)
                            except DeviceError as exc:
                                fault = f"{_source_name(src)}: {exc}"
                                break
                            if eps is not None:
                                eps, _ = self.safety.clamp_correction(eps)
                                delta = delta + eps
                                target = pose_add(target, eps)
                                got = True
                        mark()
                    if fault is not None:
                        ch.hold(fault, now)  # stops the arm
                        paused = fault.startswith("paused:")
                        limit_s = cfg.max_pause_s if paused else cfg.hold_timeout_s
                        if self.safety.held_s(now) >= limit_s:
                            aborted = f"held {limit_s:g} s: {fault}"
                            sched.end_cycle()
                            break
                        sched.end_cycle()
                        continue
                    # motion restarts only from the measured state (after a hold or a freeze)
                    ch.resume(q, np.asarray(state.dq, dtype=float), now)
                    # 4. IK
                    if self._ik_kin is not None and self._jac_v is not None:
                        dq_ik = self._ik_kin(q, p, R, J, target, self.dt_s)
                    else:
                        dq_ik = self.ik.velocity(q, target, self.dt_s)
                    if not np.isfinite(dq_ik).all():  # decelerate smoothly instead
                        self.safety.counts["ik_non_finite"] += 1
                        dq_ik = np.zeros_like(q)
                    mark()
                    # 5. ruckig
                    _, dq_s, _ = self.smoother.step_velocity(dq_ik)
                    mark()
                    # 6. safety
                    cmd = self.safety.limit(
                        q, dq_s, ch.dq_prev, ch.ddq_prev, touching=touching, jacobian_v=J[:3]
                    )
                    if cmd.changed:
                        self.smoother.resync(q, cmd.dq, cmd.ddq)
                    mark()
                    # 7. command (not if this cycle was frozen after its read: stale state)
                    if sched.overdue():
                        ch.invalidate()
                    else:
                        ch.send(cmd.dq, cmd.ddq, now)
                    mark()
                    # 8. record (one row per tau; a pause overwrites the row of its tau)
                    if tau_i < n_taus:
                        poses[tau_i] = pose_now
                        deltas[tau_i] = delta
                        corrected[tau_i] |= got
                        if (
                            cfg.pause_while_correcting
                            and touching
                            and paused_cycles * self.dt_s < cfg.max_pause_s
                        ):
                            paused_cycles += 1
                        else:
                            tau_i += 1
                    else:
                        # holding the final pose: corrections made now belong to the last tau
                        poses[-1] = pose_now
                        deltas[-1] = delta
                        corrected[-1] |= got
                        settle += 1
                    mark()
                    sched.end_cycle()
                    if tau_i >= n_taus and settle >= settle_cycles:
                        break
                else:
                    aborted = f"cycle budget of {max_cycles} exhausted (pauses and holds too long)"
        finally:
            ch.stop()
            if activated_here:
                with contextlib.suppress(DeviceError):
                    self.arm.deactivate()
        n_rec = tau_i if tau_i < n_taus else n_taus
        stats = sched.stats()
        result = LoopResult(
            taus=taus[:n_rec].copy(),
            poses=poses[:n_rec].copy(),
            deltas=deltas[:n_rec].copy(),
            corrected=corrected[:n_rec].copy(),
            followed_mean=follows_mean,
            stats=stats,
            holds=list(self.safety.holds),
            aborted=aborted,
            safety_counts=dict(self.safety.counts),
        )
        result.technique = self.technique
        if dataset is not None and adapt:
            if aborted is not None:
                result.note = "execution aborted: policy not adapted"
            elif self.config.mode == "refine" and not result.corrected.any():
                result.note = "no correction received: nothing to refine, policy unchanged"
            else:
                result.policy, result.dataset = self._adapt(dataset, result)
        return result

    # -- internals ---------------------------------------------------------------------------------
    def _adapt(self, dataset: Any, result: LoopResult) -> tuple[Any, Any]:
        from tpc_hw.policy import tpc

        if self.config.mode == "reuse":
            return tpc.reuse(self.policy, dataset, result.execution)
        return tpc.refine(self.policy, dataset, result.execution, scheme=self.config.refine_scheme)

    def _stop_arm(self) -> None:
        with contextlib.suppress(DeviceError):
            self.arm.stop()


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
