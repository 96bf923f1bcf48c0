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

Operator pause: :meth:`TeleopLoop.pause` (any thread) holds the arm like a stale device, with
reason ``paused: <reason>``, until :meth:`TeleopLoop.resume`; motion restarts from the measured
state (the smoother is reset), as in :class:`~tpc_hw.control.loop.TpcLoop`. The hold time of a
pause is bounded by ``hold_timeout_s`` too (the teacher's recording ends), and a pause and a
device fault are timed apart.
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from tpc_hw.clock import Clock, MonotonicClock
from tpc_hw.control.loop import _check_clock
from tpc_hw.control.poses import align_quat, normalize_pose
from tpc_hw.control.safety import HoldEvent, SafetyConfig, SafetySupervisor
from tpc_hw.control.scheduler import ArmChannel, CycleScheduler, LoopStats
from tpc_hw.control.settings import TeleopConfig
from tpc_hw.control.smoothing import JointSmoother
from tpc_hw.errors import DeviceError, StaleDataError
from tpc_hw.interfaces import ArmJoints, ImuArray, State
from tpc_hw.robot.models import check_one_limits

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
        check_one_limits(arm, model)  # the one set of limits: the arm's
        self.safety = SafetySupervisor(arm.limits, self.dt_s, safety, stop=self._stop_arm)
        self.smoother = JointSmoother(arm.limits, self.dt_s, scale=self.config.smoothing_scale)
        self.channel = ArmChannel(arm, self.smoother, self.safety)
        self.scheduler: CycleScheduler | None = None
        self._paused = threading.Event()
        from tpc_hw.teleop.human_arm import arm_kernel

        kernels = arm_kernel()
        if kernels is not None:  # the per-sample kernels load now, not in the first cycle
            kernels.load_once()
        self._pause_reason = ""

    def pause(self, reason: str = "operator pause") -> None:
        """Hold the arm still from the next cycle until :meth:`resume`. Any thread."""
        self._pause_reason = reason
        self._paused.set()

    def resume(self) -> None:
        """End an operator pause; motion restarts from the measured state. Any thread."""
        self._paused.clear()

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
        q_targets = np.full((n, len(self.arm.limits.q_min)), np.nan)
        sched = CycleScheduler(self.clock, cfg.rate_hz, TELEOP_STAGES, n)
        self.scheduler = sched
        ch = self.channel
        ch.need_reset = True
        arm_name = ch.name
        imu_name = getattr(self.imu, "name", "imu")
        activated_here = self.arm.state is not State.ACTIVE
        if activated_here:
            self.arm.activate()
        aborted: str | None = None
        ref_quat: np.ndarray | None = None
        rec = 0
        held_paused: bool | None = None  # the kind of the current hold: pause or fault
        mark = sched.mark
        try:
            with sched.running():
                while sched.next_index < n:  # n periods of wall (or simulated) time
                    now = sched.wait()
                    if sched.frozen:  # the loop itself was stopped: restart from measured
                        ch.invalidate()
                    if self.safety.estopped:
                        aborted = f"e-stop: {self.safety.estop_reason}"
                        break
                    fault: str | None = None
                    if self._paused.is_set():
                        fault = f"paused: {self._pause_reason}"
                    try:
                        state = self.arm.read_latest(cfg.max_age_s)
                    except DeviceError as exc:
                        fault = fault or f"{arm_name}: {exc}"
                    if fault is None:
                        try:
                            frame = self.imu.read_latest(cfg.max_age_s)
                        except DeviceError as exc:
                            fault = f"{imu_name}: {exc}"
                    mark()
                    if fault is None:
                        try:
                            human = self.calibration.angles(np.asarray(frame.quat))
                            q_t = self.retarget(human)
                        except ValueError as exc:  # NaN or non-unit quaternions
                            fault = f"{imu_name}: bad sample: {exc}"
                    mark()
                    if fault is not None:
                        paused = fault.startswith("paused:")
                        restart = held_paused is not None and held_paused != paused
                        held_paused = paused
                        ch.hold(fault, now, restart=restart)  # stops the arm
                        if self.safety.held_s(now) >= cfg.hold_timeout_s:
                            aborted = f"held {cfg.hold_timeout_s:g} s: {fault}"
                            sched.end_cycle()
                            break
                        sched.end_cycle()
                        continue
                    held_paused = None
                    q = np.asarray(state.q, dtype=float)
                    ch.resume(q, np.asarray(state.dq, dtype=float), now)
                    q_s, dq_s, _ = self.smoother.step_position(q_t)
                    dq_want = dq_s + cfg.tracking_gain * (q_s - q)
                    mark()
                    J = np.asarray(self.model.jacobian(q))
                    cmd = self.safety.limit(
                        q, dq_want, ch.dq_prev, ch.ddq_prev, jacobian_v=J[:3]
                    )
                    mark()
                    if sched.overdue():  # frozen after its read: do not send stale work
                        ch.invalidate()
                    else:
                        ch.send(cmd.dq, cmd.ddq, now)
                    mark()
                    pose = normalize_pose(self.model.fk(q))
                    if ref_quat is None:
                        ref_quat = pose
                    pose = align_quat(pose, ref_quat)
                    rows[rec, 0] = (now - sched.t0_ns) * 1e-9
                    rows[rec, 1:] = pose
                    q_targets[rec] = q_t
                    rec += 1
                    mark()
                    sched.end_cycle()
        finally:
            ch.stop()
            if activated_here:
                with contextlib.suppress(DeviceError):
                    self.arm.deactivate()
        return TeleopResult(
            rows[:rec].copy(), q_targets[:rec].copy(), sched.stats(), list(self.safety.holds),
            aborted,
        )

    def _stop_arm(self) -> None:
        with contextlib.suppress(DeviceError):
            self.arm.stop()
