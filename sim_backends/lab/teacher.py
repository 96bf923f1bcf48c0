"""The simulated teacher: demonstrates by teleoperation and corrects by touch.

Demonstrations. The teacher aims at the object's grasp pose (moved along the object's free axis
where it has one), with a *systematic* offset of its own that teleoperation cannot remove (the
papers: the teacher cannot see the hand precisely from where they stand), plus per-demonstration
noise that grows after the fourth demonstration (fatigue: "more teleoperation adds
variability", 002 Sec 3.2.2). The teacher moves its own arm along a minimum-jerk joint path; the
sim IMUs measure it, and the teleoperation pipeline of the core turns it into iCub joint targets
(human angles -> retargeting -> smoothing -> safety -> arm). See :mod:`.experiments`.

Corrections. While the robot executes, the teacher watches the hand at a few key moments and,
when the hand is off its aim by more than it accepts, swipes the Ergonomic Touchpads for a short
while. The swipe is chosen so that the loop's mapping M moves the hand toward the aim: the
desired wrist twist is turned into pad slides with the pseudo-inverse of the seed matrix of M
(the inverse of what the pads' :func:`~tpc_hw.control.mapping.wrist_twist` computes). The
teacher does not know the loop's internals beyond the gains a lab would tell them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from tpc_hw.control.mapping import wrist_twist
from tpc_hw.robot.kinematics import ArmModel, rotation_from_quat_wxyz
from tpc_hw.sim_backends.lab.world import GraspRegion, Task

ACCEPT_FRACTION = 0.4
"""The teacher leaves the hand alone once it is within this fraction of the grasp tolerances."""


MOVING_TOLERANCE_FACTOR = 3.0
"""Before the motion ends the teacher corrects only errors this many times its tolerance."""


LAG_WINDOW_S = 1.0
"""How far behind the motion the teacher assumes the arm can be (s)."""


SATISFIED_FACTOR = 2.0
"""After an execution the teacher keeps it for teaching only if the hand ended within this many
times its acceptance of the aim (position and orientation): a person does not teach with an
execution that went wrong (e.g. the arm stuck at a joint limit while they swiped)."""


FINE_FROM = 0.85
"""From this fraction of the motion on (the hand near its end, the execution paused while the
teacher swipes) the teacher also corrects fine errors."""


def content_with(aim: np.ndarray, pose: np.ndarray, accept_m: float, accept_rad: float) -> bool:
    """Whether a teacher accepting ``accept_m`` / ``accept_rad`` of ``aim`` is content with a
    hand that ended at ``pose`` (7,), root: within :data:`SATISFIED_FACTOR` times them."""
    err = pose_error6(aim, np.asarray(pose, dtype=float))
    return bool(np.linalg.norm(err[:3]) <= SATISFIED_FACTOR * accept_m
                and np.linalg.norm(err[3:]) <= SATISFIED_FACTOR * accept_rad)


def seed_matrix(k_v: float, k_w: float) -> np.ndarray:
    """The (6, 8) matrix of M on ``[du0..du3, dv0..dv3]`` (pixels -> wrist twist)."""
    A = np.zeros((6, 8))
    for i in range(8):
        e = np.zeros(8)
        e[i] = 1.0
        A[:, i] = wrist_twist(e[:4], e[4:], k_v, k_w)
    return A


def pose_error6(aim: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``[dp (3) m, rotation vector (3) rad]`` from ``pose`` to ``aim``, root frame."""
    dp = np.asarray(aim[:3]) - np.asarray(pose[:3])
    Ra = rotation_from_quat_wxyz(aim[3:])
    Rp = rotation_from_quat_wxyz(pose[3:])
    return np.concatenate([dp, Rotation.from_matrix(Ra @ Rp.T).as_rotvec()])


@dataclass
class TeacherStyle:
    """How this teacher demonstrates and corrects (the knobs of the simulated human)."""

    bias_pos_m: float = 0.008
    """Size of the systematic teleoperation offset near the target (m)."""
    bias_rot_deg: float = 10.0
    noise_pos_m: float = 0.010
    """Per-demonstration aim noise (m, 1 sigma per axis), demonstrations 1-4."""
    noise_rot_deg: float = 6.0
    fatigue: float = 2.2
    """Noise multiplier for demonstrations 5 and later."""
    start_noise_rad: float = 0.10
    """Spread of the arm posture a demonstration starts from (rad, per joint)."""
    accept_pos_m: float = 0.006
    """The teacher leaves the robot alone when the hand is this close to its aim..."""
    accept_rot_deg: float = 4.0
    first_check: float = 0.6
    """...and starts watching the hand at this fraction of the execution,"""
    check_every_s: float = 0.35
    """then looks again this long after each look or swipe (s): a closed-loop human."""
    max_swipe_m: float = 0.02
    max_swipe_deg: float = 10.0
    """The largest correction one swipe aims for (position, orientation)."""
    swipe_s: float = 0.25
    """Duration of one swipe (s)."""
    correct_gain: float = 1.0
    """Fraction of the seen error one swipe tries to remove."""
    touch_bias: bool = False
    """Whether the teacher's touch corrections aim with the same systematic offset as its
    teleoperation (False: by touch, standing beside the hand, the teacher sees the grasp)."""
    max_swipes: int = 12
    """A person gives up after this many swipes in one execution (bounded effort)."""


@dataclass
class SimTeacher:
    """A reproducible simulated teacher (``seed``) with its own systematic offsets per task."""

    seed: int = 0
    style: TeacherStyle = field(default_factory=TeacherStyle)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng([self.seed, 0x7EAC])
        self._bias: dict[str, np.ndarray] = {}

    def bias(self, task: Task) -> np.ndarray:
        """The teacher's systematic offset for a task: ``[dp (3) m, rotvec (3) rad]``."""
        if task.name not in self._bias:
            r = np.random.default_rng([self.seed, sum(map(ord, task.name))])
            d = r.normal(size=3)
            d /= np.linalg.norm(d)
            w = r.normal(size=3)
            w /= np.linalg.norm(w)
            self._bias[task.name] = np.concatenate(
                [d * self.style.bias_pos_m, w * np.deg2rad(self.style.bias_rot_deg)]
            )
        return self._bias[task.name]

    def demo_aim(self, task: Task, index: int, base: np.ndarray | None = None) -> np.ndarray:
        """The hand pose the teacher actually reaches in demonstration ``index`` (0-based).

        ``base``: where the teacher means to go if not the task's own aim (e.g. above the
        basket wherever the other hand put it).
        """
        s = self.style
        k = 1.0 if index < 4 else s.fatigue
        aim = task.aim(self.rng) if base is None else np.asarray(base, dtype=float)
        b = self.bias(task)
        dp = b[:3] + self.rng.normal(scale=s.noise_pos_m * k, size=3)
        dw = b[3:] + self.rng.normal(scale=np.deg2rad(s.noise_rot_deg) * k, size=3)
        return apply_offset(aim, np.concatenate([dp, dw]))

    def start_posture(self, q_home: np.ndarray, model: ArmModel) -> np.ndarray:
        q = np.asarray(q_home) + self.rng.normal(scale=self.style.start_noise_rad, size=7)
        return model.limits.clip_q(q)

    def correction_aim(self, task: Task) -> np.ndarray:
        """Where the teacher guides the hand by touch: the grasp pose, on the free axis (and
        off by the teleoperation offset if ``style.touch_bias``)."""
        aim = task.aim(self.rng)
        return apply_offset(aim, self.bias(task)) if self.style.touch_bias else aim


def apply_offset(pose: np.ndarray, off6: np.ndarray) -> np.ndarray:
    out = np.array(pose, dtype=float)
    out[:3] += off6[:3]
    R = Rotation.from_rotvec(off6[3:]) * Rotation.from_quat([pose[4], pose[5], pose[6], pose[3]])
    x, y, z, w = R.as_quat()
    q = np.array([w, x, y, z])
    if np.dot(q, pose[3:]) < 0:
        q = -q
    out[3:] = q
    return out


class TouchCorrector:
    """The teacher's hands on the touchpads during one execution.

    Call :meth:`step` once per control cycle with the loop time and the measured joints. From
    ``first_check`` of the execution on, the teacher looks at the hand every ``check_every_s``;
    if it is off ``aim`` by more than the teacher accepts, the teacher swipes the five pads for
    ``swipe_s``. The swipe is the one whose effect through M best removes the seen error: a
    practised teacher knows how the arm answers a slide, which we model by the local response
    of the mapping (``mapping.joint_increment``, then forward kinematics) to each pad axis,
    inverted by least squares (position in m and orientation weighted 0.1 m/rad).
    ``touchpads`` needs ``swipe(pad, du_px_s, dv_px_s, duration_s)``.
    """

    PROBE_PX = 10.0
    ROT_WEIGHT_M = 0.1

    def __init__(
        self,
        teacher: SimTeacher,
        aim: np.ndarray,
        touchpads: object,
        model: ArmModel,
        duration_s: float,
        mapping: object,
        policy: object | None = None,
        region: GraspRegion | None = None,
        robot_waits: bool = True,
    ) -> None:
        self.teacher = teacher
        self.aim = np.asarray(aim, dtype=float)
        self.touchpads = touchpads
        self.model = model
        self.mapping = mapping
        self.duration_s = duration_s
        self.policy = policy
        self.accept_pos_m = teacher.style.accept_pos_m
        self.accept_rot_rad = float(np.deg2rad(teacher.style.accept_rot_deg))
        if region is not None:  # the teacher knows what a good grasp needs, and stops there
            self.accept_pos_m = max(self.accept_pos_m, ACCEPT_FRACTION * min(region.tol_xyz))
            self.accept_rot_rad = max(self.accept_rot_rad, ACCEPT_FRACTION * region.tol_angle_rad)
        self._next_check = teacher.style.first_check * duration_s
        self._t0: int | None = None
        self.swipes = 0
        self.errors: list[float] = []
        self._last_size: float | None = None
        self._track: np.ndarray | None = None
        self._track_mu = np.zeros((0, 7))
        self.robot_waits = robot_waits
        self.waited_s = 0.0
        """How long the robot has waited for the teacher's touch so far (s)."""
        self._last_t: float | None = None
        self.trace: list[tuple[float, float, float, bool]] = []
        """Per look: (phase s, predicted end error m, rad, swiped)."""

    def phase(self, t: float) -> float:
        """Where in the motion the robot is, as the teacher sees it (s): the time since the
        start less the time the robot stood waiting while the teacher touched the pads (the
        execution pauses during a touch, 002 footnote 2)."""
        return t - self.waited_s

    def satisfied(self, pose: np.ndarray) -> bool:
        """Whether the teacher is content with where the hand ended (``pose`` (7,), root)."""
        return content_with(self.aim, pose, self.accept_pos_m, self.accept_rot_rad)

    def response(self, q: np.ndarray) -> np.ndarray:
        """(6, 10) pose change [m, rad] per pixel of [du0..du4, dv0..dv4] at joints ``q``."""
        pose0 = self.model.fk(q)
        E = np.zeros((6, 10))
        for i in range(10):
            du, dv = np.zeros(5), np.zeros(5)
            (du if i < 5 else dv)[i % 5] = self.PROBE_PX
            dq = self.mapping.joint_increment(q, du, dv)
            E[:, i] = pose_error6(self.model.fk(q + dq), pose0) / self.PROBE_PX
        return E

    def expected_final(self, t: float, pose: np.ndarray) -> np.ndarray:
        """Where the teacher expects the hand to end if left alone: the present pose carried by
        the rest of the motion the teacher has seen the robot make (``policy``'s mean from
        ``t`` to the end). Without a policy, the present pose."""
        T = float(self.policy.duration_s) if self.policy is not None else 0.0
        if self.policy is None or t >= T:
            return pose
        if self._track is None:
            self._track = np.linspace(0.0, T, 80)
            self._track_mu = np.array([self.policy.predict(float(x))[0] for x in self._track])
        # the arm lags the motion: judge from the point of the motion the hand is at now
        seen = (self._track <= t + 1e-9) & (self._track >= t - LAG_WINDOW_S)
        if not seen.any():
            seen = self._track <= t + 1e-9
        d = np.linalg.norm(self._track_mu[seen, :3] - pose[:3], axis=1)
        mu_t = self._track_mu[seen][int(np.argmin(d))]
        mu_T = self._track_mu[-1]
        out = np.array(pose, dtype=float)
        out[:3] += mu_T[:3] - mu_t[:3]
        turn = rotation_from_quat_wxyz(mu_T[3:]) @ rotation_from_quat_wxyz(mu_t[3:]).T
        R = Rotation.from_matrix(turn @ rotation_from_quat_wxyz(pose[3:]))
        x, y, z, w = R.as_quat()
        out[3:] = (w, x, y, z)
        return out

    def step(self, t_ns: int, q: np.ndarray) -> None:
        if self._t0 is None:
            self._t0 = t_ns
        t = (t_ns - self._t0) * 1e-9
        if self._last_t is not None and self.robot_waits and bool(self.mapping.touching):
            self.waited_s += t - self._last_t  # the robot stood still during the last cycle
        self._last_t = t
        s = self.teacher.style
        ph = self.phase(t)
        if t < self._next_check or ph < s.first_check * self.duration_s:
            return
        pose = self.model.fk(q)
        self._next_check = t + s.check_every_s
        err = pose_error6(self.aim, self.expected_final(ph, pose))
        size = float(np.linalg.norm(err[:3]) + self.ROT_WEIGHT_M * np.linalg.norm(err[3:]))
        self.errors.append(size)
        # while the arm still moves the teacher steps in only for gross errors; fine ones are
        # judged once the motion is over (the expected end pose is only a guess before)
        k = 1.0 if ph >= FINE_FROM * self.duration_s else MOVING_TOLERANCE_FACTOR
        e_pos, e_rot = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        self.trace.append((ph, e_pos, e_rot, False))
        if e_pos <= k * self.accept_pos_m and e_rot <= k * self.accept_rot_rad:
            return  # the hand is heading where the teacher wants it: hands off
        if self.swipes >= s.max_swipes:
            return
        if self._last_size is not None and size > 0.95 * self._last_size:
            # the arm has not followed the last swipe (yet): a person waits instead of pushing
            self._last_size = None
            return
        self._last_size = size
        w = np.array([1.0, 1.0, 1.0, self.ROT_WEIGHT_M, self.ROT_WEIGHT_M, self.ROT_WEIGHT_M])
        # one swipe moves the hand a hand-span at most: larger errors take several swipes
        scale = min(
            1.0,
            s.max_swipe_m / max(np.linalg.norm(err[:3]), 1e-9),
            np.deg2rad(s.max_swipe_deg) / max(np.linalg.norm(err[3:]), 1e-9),
        )
        err = err * scale
        E = self.response(q)
        pixels = np.linalg.lstsq(E * w[:, None], err * w * s.correct_gain, rcond=1e-3)[0]
        for pad in range(5):
            du, dv = pixels[pad], pixels[5 + pad]
            if abs(du) + abs(dv) > 0.5:
                self.touchpads.swipe(pad, du / s.swipe_s, dv / s.swipe_s, s.swipe_s)
        self._next_check = t + s.swipe_s + s.check_every_s
        self.swipes += 1
        self.trace[-1] = (ph, e_pos, e_rot, True)
