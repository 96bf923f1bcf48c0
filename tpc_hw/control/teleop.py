"""IMU teleoperation, the demonstration modality of TPC (001 Sec IV-A, 002 Sec 3.1).

Every period, at absolute deadlines on the injected clock::

    IMU frame (3 segment quaternions, wxyz)          ImuArray.read_latest
      -> human arm angles (7,) rad                   NPoseCalibration.angles   (xsens_xbus.md §7)
      -> iCub arm joint targets (7,) rad             Retargeting (signs, offsets, limits)
      -> ruckig, position interface                  jerk-limited, real limits
      -> dq = dq_ruckig + k (q_ruckig - q)           velocity stream with position feedback
      -> safety (limits, hand-speed cap)             SafetySupervisor
      -> ArmJoints.send_velocity
    record [tau, f(q)] (the measured hand pose)      the demonstration row, 8-D

The calibration is taken first (:meth:`TeleopLoop.calibrate`) while the teacher holds the
N-pose; the same loop runs with the simulated IMUs and the XSens driver. A stale or failed IMU or
arm holds the arm still with the reason; motion resumes from the measured state (ruckig reset)
once the data is fresh again, and a hold longer than ``hold_timeout_s`` ends the recording.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from tpc_hw.clock import Clock, MonotonicClock
from tpc_hw.control.loop import LoopStats, _check_clock
from tpc_hw.control.poses import align_quat, normalize_pose
from tpc_hw.control.safety import HoldEvent, SafetyConfig, SafetySupervisor
from tpc_hw.control.settings import TeleopConfig
from tpc_hw.control.smoothing import JointSmoother
from tpc_hw.errors import DeviceError, StaleDataError
from tpc_hw.interfaces import ArmJoints, ImuArray, State

TELEOP_STAGES: tuple[str, ...] = ("read", "retarget", "smooth", "safety", "command", "record")


@dataclass
class TeleopResult:
    """A recorded demonstration.

    ``demonstration`` (T, 8): rows ``[tau (s from the start), x, y, z (m, root), qw, qx, qy, qz]``
    of the measured hand pose. ``q_targets`` (T, 7) rad: the retargeted joint targets.
    """

    demonstration: np.ndarray
    q_targets: np.ndarray
    stats: LoopStats
    holds: list[HoldEvent]
    aborted: str | None = None

    @property
    def completed(self) -> bool:
        return self.aborted is None


class TeleopLoop:
    """IMU -> human angles -> iCub joints -> smoothing/safety -> arm, recording the hand pose.

    ``model``: kinematics with ``fk`` and ``jacobian`` (``tpc_hw.robot.kinematics.ArmModel``).
    ``retarget``: a ``tpc_hw.teleop.Retargeting`` (default: the table for ``config.side``).
    ``calibration``: an ``NPoseCalibration`` (default: taken by :meth:`calibrate`).
    """

    def __init__(
        self,
        imu: ImuArray,
        arm: ArmJoints,
        *,
        model: Any,
        retarget: Any = None,
        calibration: Any = None,
        clock: Clock | None = None,
        config: TeleopConfig | None = None,
        safety: SafetyConfig | None = None,
    ) -> None:
        self.imu = imu
        self.arm = arm
        self.model = model
        self.config = config or TeleopConfig()
        if retarget is None:
            from tpc_hw.teleop import Retargeting

            retarget = Retargeting(side=self.config.side, limits=arm.limits)
        self.retarget = retarget
        self.calibration = calibration
        self.clock: Clock = clock or getattr(arm, "clock", None) or MonotonicClock()
        self.dt_s = 1.0 / self.config.rate_hz
        _check_clock(self.clock, arm, imu)
        self.period_ns = round(1e9 / self.config.rate_hz)
        self.safety = SafetySupervisor(arm.limits, self.dt_s, safety, stop=self._stop_arm)
        self.smoother = JointSmoother(arm.limits, self.dt_s, scale=self.config.smoothing_scale)

    def estop(self, reason: str = "e-stop") -> None:
        """Stop the arm now and end the recording. Any thread."""
        self.safety.estop(reason)

    def _wait_imu(self) -> Any:
        deadline = self.clock.now_ns() + round(self.config.first_sample_timeout_s * 1e9)
        while True:
            try:
                return self.imu.read_latest(self.config.max_age_s)
            except StaleDataError:
                if self.clock.now_ns() >= deadline:
                    raise
                self.clock.sleep_until(self.clock.now_ns() + self.period_ns)

    def calibrate(self) -> Any:
        """Take the N-pose calibration from the newest IMU frame (the teacher holds the N-pose)."""
        from tpc_hw.teleop import NPoseCalibration

        frame = self._wait_imu()
        self.calibration = NPoseCalibration.from_npose(
            np.asarray(frame.quat), side=self.config.side
        )
        return self.calibration

    def run(self, duration_s: float) -> TeleopResult:
        """Teleoperate for ``duration_s`` seconds and return the recorded demonstration."""
        if duration_s <= 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s}")
        if self.calibration is None:
            self.calibrate()
        cfg = self.config
        n = int(round(duration_s / self.dt_s)) + 1
        rows = np.full((n, 8), np.nan)
        q_targets = np.full((n, 7), np.nan)
        stage_ns = np.zeros((n, len(TELEOP_STAGES)), dtype=np.int64)
        compute_ns = np.zeros(n, dtype=np.int64)
        jitter_ns = np.zeros(n, dtype=np.int64)
        activated_here = self.arm.state is not State.ACTIVE
        if activated_here:
            self.arm.activate()
        dq_prev = np.zeros(7)
        ddq_prev = np.zeros(7)
        need_reset = True
        aborted: str | None = None
        ref_quat: np.ndarray | None = None
        rec = 0
        missed = 0
        pc = time.perf_counter_ns
        wall0 = pc()
        t0 = self.clock.now_ns()
        c = 0
        k = 0
        try:
            while k < n:
                tick = t0 + k * self.period_ns
                self.clock.sleep_until(tick)
                now = self.clock.now_ns()
                jitter_ns[c] = now - tick
                s0 = pc()
                st = stage_ns[c]
                if self.safety.estopped:
                    aborted = f"e-stop: {self.safety.estop_reason}"
                    break
                fault: str | None = None
                try:
                    state = self.arm.read_latest(cfg.max_age_s)
                except DeviceError as exc:
                    fault = f"{getattr(self.arm, 'name', 'arm')}: {exc}"
                if fault is None:
                    try:
                        frame = self.imu.read_latest(cfg.max_age_s)
                    except DeviceError as exc:
                        fault = f"{getattr(self.imu, 'name', 'imu')}: {exc}"
                s1 = pc()
                st[0] = s1 - s0
                if fault is None:
                    try:
                        human = self.calibration.angles(np.asarray(frame.quat))
                        q_t = self.retarget(human)
                    except ValueError as exc:  # NaN or non-unit quaternions from the device
                        fault = f"{getattr(self.imu, 'name', 'imu')}: bad sample: {exc}"
                s2 = pc()
                st[1] = s2 - s1
                if fault is not None:
                    self.safety.hold(fault, now)  # stops the arm
                    dq_prev[:] = 0.0
                    ddq_prev[:] = 0.0
                    need_reset = True
                    if self.safety.held_s(now) >= cfg.hold_timeout_s:
                        aborted = f"held {cfg.hold_timeout_s:g} s: {fault}"
                        compute_ns[c] = pc() - s0
                        c += 1
                        break
                else:
                    q = np.asarray(state.q, dtype=float)
                    if need_reset:
                        self.safety.release(now)
                        self.smoother.reset(q, np.asarray(state.dq, dtype=float))
                        dq_prev = self.smoother.dq.copy()
                        ddq_prev[:] = 0.0
                        need_reset = False
                    q_s, dq_s, _ = self.smoother.step_position(q_t)
                    dq_want = dq_s + cfg.tracking_gain * (q_s - q)
                    s3 = pc()
                    st[2] = s3 - s2
                    J = np.asarray(self.model.jacobian(q))
                    cmd = self.safety.limit(q, dq_want, dq_prev, ddq_prev, jacobian_v=J[:3])
                    s4 = pc()
                    st[3] = s4 - s3
                    try:
                        self.arm.send_velocity(cmd.dq)
                        dq_prev, ddq_prev = cmd.dq, cmd.ddq
                    except DeviceError as exc:
                        self.safety.hold(f"{getattr(self.arm, 'name', 'arm')}: {exc}", now)
                        need_reset = True
                    s5 = pc()
                    st[4] = s5 - s4
                    pose = normalize_pose(self.model.fk(q))
                    if ref_quat is None:
                        ref_quat = pose
                    pose = align_quat(pose, ref_quat)
                    rows[rec, 0] = (now - t0) * 1e-9
                    rows[rec, 1:] = pose
                    q_targets[rec] = q_t
                    rec += 1
                    st[5] = pc() - s5
                compute_ns[c] = pc() - s0
                c += 1
                k += 1
                now = self.clock.now_ns()
                if now > t0 + k * self.period_ns:
                    missed += 1
                    k = max(k, -(-(now - t0) // self.period_ns))
        finally:
            self._stop_arm()
            if activated_here:
                with contextlib.suppress(DeviceError):
                    self.arm.deactivate()
        stats = LoopStats(
            cfg.rate_hz,
            c,
            missed,
            compute_ns[:c].copy(),
            jitter_ns[:c].copy(),
            stage_ns[:c].copy(),
            (pc() - wall0) * 1e-9,
            TELEOP_STAGES,
        )
        return TeleopResult(
            rows[:rec].copy(), q_targets[:rec].copy(), stats, list(self.safety.holds), aborted
        )

    def _stop_arm(self) -> None:
        with contextlib.suppress(DeviceError):
            self.arm.stop()
