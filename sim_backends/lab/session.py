"""The simulated lab on the default rig: devices on one simulated clock, and the three motions
the experiments are made of (teleoperated demonstration, corrected execution, moving home).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from tpc_hw.config import Rig, load_rig
from tpc_hw.control.loop import LoopResult, TpcLoop
from tpc_hw.control.mapping import TouchpadCorrection
from tpc_hw.control.rig_session import RigSession
from tpc_hw.control.settings import LoopConfig, TeleopConfig
from tpc_hw.control.teleop import TeleopLoop
from tpc_hw.errors import TpcHwError
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.robot.models import arm_model_for
from tpc_hw.sim_backends.lab.teacher import SimTeacher, TouchCorrector
from tpc_hw.sim_backends.lab.world import Task
from tpc_hw.teleop import Retargeting

Q_HOME = np.deg2rad([-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0])
"""Pre-reach posture every execution starts from (rad)."""

DEMO_S = 4.0
"""Duration of the reaching motion of a demonstration (s)..."""
HOLD_S = 1.0
WAIT_S = 0.7
"""A demonstration starts from rest: the teacher waits this long before moving (s)."""
"""...after which the teacher holds the grasp pose still (s), as people do before grasping;
it gives the regression a well-supported end instead of a boundary."""

PAUSE_WHILE_CORRECTING = True
"""The execution waits while the teacher swipes the touchpads (002 footnote 2)."""
"""Duration of one reaching motion (s)."""


LAB_LOOP_RATE_HZ = 50.0
"""Rate of the lab's control loops (teleoperation and TPC) and of its simulated IMUs and
touchpads (Hz); the rig's default is 100 Hz. The lab's motions last seconds and the teacher
looks at the hand every 0.35 s, so 50 Hz changes none of the experiments' outcomes (checked:
the quick demo's findings hold at both rates) and halves the cost of every simulated motion."""
LAB_ARM_RATE_HZ = 100.0
"""State samples per second of the lab's simulated arms: twice the loop rate, so the latest
sample a loop reads is at most half a period old; the boards' 1 kHz (the default rig) made the
arm's sampling the largest cost of the demo without changing what the loops see."""
LAB_ARM_SUBSTEP_S = 0.005
"""Integration substep of the lab's arms (s): the first-order tracking is integrated exactly,
substeps only locate the moment a joint meets its limit."""


def lab_rig() -> Rig:
    """The embedded default rig with the lab's cheaper arm sampling (see LAB_ARM_RATE_HZ)."""
    rig = load_rig(None)
    devices = {}
    for name, spec in rig.devices.items():
        if spec.backend == "sim.arm":
            cfg = dataclasses.replace(
                spec.config, rate_hz=LAB_ARM_RATE_HZ, max_substep_s=LAB_ARM_SUBSTEP_S
            )
            spec = dataclasses.replace(spec, config=cfg)
        elif spec.backend in ("sim.imu", "sim.touchpads"):
            spec = dataclasses.replace(
                spec, config=dataclasses.replace(spec.config, rate_hz=LAB_LOOP_RATE_HZ)
            )
        devices[name] = spec
    return dataclasses.replace(rig, devices=devices)


class LabError(TpcHwError):
    """A step of the simulated lab failed (a motion aborted, a device held)."""


def min_jerk(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class TeacherInTheLoop:
    """CorrectionSource: the teacher acts on the touchpads, then M maps what the pads measured."""

    def __init__(self, corrector: TouchCorrector, mapping: TouchpadCorrection) -> None:
        self.corrector = corrector
        self.mapping = mapping

    @property
    def touching(self) -> bool:
        return self.mapping.touching

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        self.corrector.step(t_ns, q)
        return self.mapping.correction(t_ns, q, pose)


@dataclass
class Lab:
    """The default rig opened on a simulated clock, with a model and IK per arm."""

    session: RigSession
    models: dict[str, ArmModel] = field(default_factory=dict)
    iks: dict[str, IkController] = field(default_factory=dict)
    retargets: dict[str, Retargeting] = field(default_factory=dict)
    on_loop: Callable[[Any, str | None], Any] | None = None
    """An observer (``tpc-hw demo --view``) shown every loop before it runs, with the lab task
    it is for (None: a teleoperated demonstration)."""

    @classmethod
    def open(cls, rig: Any = None) -> Lab:
        session = RigSession.open(lab_rig() if rig is None else rig)
        lab = cls(session)
        for side in ("right", "left"):
            lab.models[side] = arm_model_for(session.arm(side))  # its model, its limits
            lab.iks[side] = IkController(lab.models[side])
        return lab

    def close(self) -> None:
        self.session.close()

    def observe(self, loop: Any, task: str | None = None) -> None:
        """Show ``loop`` to the observer, if any (before it runs)."""
        if self.on_loop is not None:
            self.on_loop(loop, task)

    @property
    def clock(self) -> Any:
        return self.session.clock

    def arm(self, side: str) -> Any:
        return self.session.arm(side)

    def imu(self, side: str) -> Any:
        """The teacher's IMUs on the arm that teleoperates the robot's ``side`` arm."""
        return self.session.require("imu", "imu" if side == "right" else "imu_left")

    @property
    def touchpads(self) -> Any:
        return self.session.require("touchpads")

    # -- motions ---------------------------------------------------------------------------------
    def move_to(
        self, side: str, q: np.ndarray, timeout_s: float = 5.0, tol_rad: float = 2e-3
    ) -> None:
        """Bring an arm to ``q`` with a position stream (the lab's 'go home'), bounded in time."""
        arm = self.arm(side)
        arm.activate()
        q = arm.limits.clip_q(np.asarray(q, dtype=float))
        period = round(1e9 / LAB_LOOP_RATE_HZ)
        t_end = self.clock.now_ns() + round(timeout_s * 1e9)
        try:
            while self.clock.now_ns() < t_end:
                arm.send_position(q)
                self.clock.sleep_until(self.clock.now_ns() + period)
                if np.max(np.abs(arm.read().q - q)) < tol_rad:
                    break
            else:
                raise LabError(f"{side} arm did not reach {np.round(q, 3)} within {timeout_s} s")
        finally:
            arm.stop()
            arm.deactivate()
        # let the velocity decay
        self.clock.sleep_until(self.clock.now_ns() + 50_000_000)

    def ik(self, side: str, pose: np.ndarray, seed_q: Sequence[float]) -> np.ndarray:
        res = self.iks[side].solve(np.asarray(seed_q, dtype=float), pose)
        return res.q

    def human_angles_for(
        self, side: str, q: np.ndarray, guess: np.ndarray | None = None
    ) -> np.ndarray:
        """Human arm angles whose retargeting gives the iCub joints ``q`` (Newton, 6 steps)."""
        rt = self.retargets.setdefault(side, Retargeting(side=side, limits=self.arm(side).limits))
        h = np.zeros(7) if guess is None else np.array(guess, dtype=float)
        for _ in range(6):
            f = rt.unclamped(h) - q
            if np.max(np.abs(f)) < 1e-7:
                break
            J = np.empty((7, 7))
            for i in range(7):
                e = np.zeros(7)
                e[i] = 1e-6
                J[:, i] = (rt.unclamped(h + e) - rt.unclamped(h)) / 1e-6
            h = h - np.linalg.lstsq(J, f, rcond=None)[0]
        return h

    def demonstrate(
        self,
        teacher: SimTeacher,
        task: Task,
        index: int,
        duration_s: float = DEMO_S,
        aim: np.ndarray | None = None,
    ) -> np.ndarray:
        """One teleoperated demonstration, (T, 8) rows ``[tau, pose]`` of the robot's hand.

        The teacher holds the N-pose (calibration), moves to its start posture (the robot
        follows), then reaches toward its aim along a minimum-jerk path of its own arm.
        """
        side = task.side
        model = self.models[side]
        q_start = teacher.start_posture(Q_HOME, model)
        q_aim = self.ik(side, teacher.demo_aim(task, index, aim), task.grasp_q)
        h0 = self.human_angles_for(side, q_start)
        h1 = self.human_angles_for(side, q_aim, guess=h0)
        imu, arm = self.imu(side), self.arm(side)
        # before each demonstration the teacher stands in the N-pose and the IMUs get a heading
        # reset (the XSens routine): sensor heading drift accumulated so far is discarded
        imu.close()
        imu.open()
        imu.set_angles(np.zeros(7))  # N-pose
        self.clock.sleep_until(self.clock.now_ns() + 200_000_000)
        loop = TeleopLoop(
            imu,
            arm,
            model=model,
            clock=self.clock,
            config=TeleopConfig(side=side, rate_hz=LAB_LOOP_RATE_HZ),
        )
        loop.calibrate()
        self.observe(loop)
        self.move_to(side, q_start)
        imu.set_angles(h0)
        lead = loop.run(1.0)  # the robot settles on the teacher's start posture
        if not lead.completed:
            raise LabError(f"teleoperation aborted: {lead.aborted}")
        imu.set_trajectory(lambda t: h0 + (h1 - h0) * min_jerk((t - WAIT_S) / duration_s))
        res = loop.run(WAIT_S + duration_s + HOLD_S)
        if not res.completed:
            raise LabError(f"teleoperation aborted: {res.aborted}")
        imu.set_angles(h1)
        return res.demonstration

    def execute(
        self,
        policy: Any,
        task: Task,
        dataset: Any = None,
        *,
        teacher: SimTeacher | None = None,
        aim: np.ndarray | None = None,
        mode: str = "refine",
        use_delta_lambda: bool = True,
        start_q: np.ndarray | None = None,
    ) -> LoopResult:
        """One execution of ``policy`` on the task's arm; with a teacher, corrected by touch."""
        side = task.side
        model = self.models[side]
        self.move_to(side, Q_HOME if start_q is None else start_q)
        sources = []
        corrector = None
        if teacher is not None:
            tp = self.touchpads
            tp.clear()
            mapping = TouchpadCorrection(tp, model, relative=True)
            corrector = TouchCorrector(
                teacher,
                teacher.correction_aim(task) if aim is None else aim,
                tp,
                model,
                float(policy.duration_s),
                mapping,
                policy,
                task.region,
                robot_waits=PAUSE_WHILE_CORRECTING,
            )
            sources.append(TeacherInTheLoop(corrector, mapping))
        cfg = LoopConfig(
            mode=mode,
            use_delta_lambda=use_delta_lambda,
            settle_s=3.0,
            rate_hz=LAB_LOOP_RATE_HZ,
            pause_while_correcting=PAUSE_WHILE_CORRECTING,
        )
        loop = TpcLoop(
            self.arm(side),
            policy,
            model=model,
            ik=self.iks[side],
            sources=sources,
            clock=self.clock,
            config=cfg,
        )
        self.observe(loop, task.name)
        res = loop.run(dataset, adapt=dataset is not None)
        self.arm(side).deactivate()
        if not res.completed:
            raise LabError(f"execution aborted: {res.aborted}")
        res.swipes = corrector.swipes if corrector else 0
        res.corrector = corrector
        return res


def rotvec_deg(a: np.ndarray, b: np.ndarray) -> float:
    ra = Rotation.from_quat([a[4], a[5], a[6], a[3]])
    rb = Rotation.from_quat([b[4], b[5], b[6], b[3]])
    return float(np.rad2deg((ra * rb.inv()).magnitude()))
