"""The simulated teacher's hand on the ROBOSKIN forearm skin (SimSkin scripting).

:class:`SkinTeacher` produces class-typical touches for the 8 movement classes of seed 003, in
the iCub forearm frame (``r_forearm``: -x from the elbow toward the wrist, +y lateral/out for
the right arm, +z up; :mod:`tpc_hw.control.mapping`), the way a person would push the arm:

* forward / back: a slide along the forearm axis toward the hand / toward the elbow;
* up / down / in / out: a press on the face opposite to the wanted motion (push up from below,
  down from above, in from the outside, out from the inside), with a little finger drift;
* roll_out / roll_in: a slide round the circumference, in the direction the skin surface moves
  under the wanted roll about the forearm axis.

Where the skin is does not have to be known in advance: the teacher reads ``skin.layout``
((N, 3) taxel positions, m, forearm frame), takes the forearm axis as x through the layout's
centroid, and picks contact points among the taxels (for presses the taxels whose outward normal
best matches the face). Each touch varies (position, force, radius, speed, duration) with the
teacher's own random generator, so a labelling session is reproducible from its seed.

:class:`SkinTouchCorrector` is the same hand during a TPC execution: at check moments it turns
the hand's pose error into the skin class whose increment (via
:func:`tpc_hw.control.mapping.skin_class_increment`) best reduces it, and performs that touch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

FORWARD, BACK, UP, DOWN, IN, OUT, ROLL_OUT, ROLL_IN, NULL = range(9)
AXIS_TO_HAND = np.array([-1.0, 0.0, 0.0])
"""Forearm-frame direction from the elbow toward the wrist (``r_forearm``: -x)."""


@dataclass(frozen=True)
class TouchStyle:
    """Ranges the teacher draws each touch from (uniform)."""

    force_n: tuple[float, float] = (2.0, 5.0)
    radius_m: tuple[float, float] = (0.008, 0.014)
    slide_speed_m_s: tuple[float, float] = (0.06, 0.12)
    slide_length_m: tuple[float, float] = (0.05, 0.09)
    press_s: tuple[float, float] = (1.0, 2.5)
    reaction_s: tuple[float, float] = (0.6, 2.0)
    """Delay between the prompt and the touch (s)."""
    face_cos: float = 0.15
    """Contacts land where the outward normal is within this (1 - cos) of the face's normal
    (0.15: about +-30 deg round the forearm)."""
    drift_m_s: float = 0.004
    """Random finger drift during a press (m/s)."""


class SkinTeacher:
    """Class-typical touches on a skin that has ``layout`` and ``press(...)`` (SimSkin)."""

    def __init__(self, skin: Any, seed: int = 0, side: str = "right",
                 style: TouchStyle = TouchStyle()) -> None:
        self.skin = skin
        self.rng = np.random.default_rng([seed, 0x5C1])
        self.style = style
        self.lateral = 1.0 if side == "right" else -1.0
        P = np.asarray(skin.layout, dtype=np.float64)
        self.P = P
        self.centre = P.mean(axis=0)
        rad = P - self.centre
        rad[:, 0] = 0.0
        norm = np.linalg.norm(rad, axis=1, keepdims=True)
        self.normals = np.divide(rad, norm, out=np.zeros_like(rad), where=norm > 1e-9)
        self.x_range = (P[:, 0].min(), P[:, 0].max())
        self.touches = 0
        self.slide_face = np.array([0.0, 0.0, 1.0])
        """Outward normal of the face where this teacher slides (the top of the forearm)."""

    # -- geometry ----------------------------------------------------------------------------
    def _dir(self, cls: int) -> np.ndarray:
        """Forearm-frame direction of the wanted motion of a translation class."""
        up, out = np.array([0.0, 0.0, 1.0]), np.array([0.0, self.lateral, 0.0])
        return {FORWARD: AXIS_TO_HAND, BACK: -AXIS_TO_HAND, UP: up, DOWN: -up,
                IN: -out, OUT: out}[cls]

    def _roll_axis(self) -> np.ndarray:
        # roll_out turns the top of the forearm toward the outside: rotate 'up' toward 'out'
        return np.cross([0.0, 0.0, 1.0], [0.0, self.lateral, 0.0])

    def _pick(self, weights: np.ndarray) -> int:
        w = np.maximum(weights, 0.0)
        if w.sum() <= 0:
            return int(self.rng.integers(len(self.P)))
        return int(self.rng.choice(len(self.P), p=w / w.sum()))

    def _face(self, normal: np.ndarray, sharp: float = 8.0) -> np.ndarray:
        """Weights of taxels by how well their outward normal matches ``normal`` (softmax)."""
        s = self.normals @ normal
        best = s.max()
        return np.exp(sharp * (s - best)) * (s > best - self.style.face_cos)

    def _mid_x(self, margin: float) -> np.ndarray:
        lo, hi = self.x_range
        x = self.P[:, 0]
        return ((x > lo + margin) & (x < hi - margin)).astype(float) + 1e-3

    # -- touches -----------------------------------------------------------------------------
    def touch_plan(self, cls: int) -> tuple[np.ndarray, float, float, float, np.ndarray]:
        """(centre (3,) m, force N, radius m, duration s, velocity (3,) m/s) of one touch."""
        s, r = self.style, self.rng
        force = r.uniform(*s.force_n)
        radius = r.uniform(*s.radius_m)
        if cls in (FORWARD, BACK):
            lo, hi = self.x_range
            length = min(r.uniform(*s.slide_length_m), 0.8 * (hi - lo))
            speed = r.uniform(*s.slide_speed_m_s)
            d = self._dir(cls)
            # start so that the slide stays on the skin: upstream of the middle
            i = self._pick(self._face(self.slide_face, 3.0))
            c = self.P[i].copy()
            # start upstream so that the whole slide stays on the patch
            c[0] = hi - r.uniform(0.0, 0.2) * (hi - lo - length) if d[0] < 0 else \
                lo + r.uniform(0.0, 0.2) * (hi - lo - length)
            return c, force, radius, length / speed, d * speed
        if cls in (ROLL_OUT, ROLL_IN):
            length = r.uniform(*s.slide_length_m) * 0.7
            speed = r.uniform(*s.slide_speed_m_s) * 0.7
            i = self._pick(self._face(self.slide_face, 3.0) * self._mid_x(0.01))
            n = self.normals[i]
            sign = 1.0 if cls == ROLL_OUT else -1.0
            tangent = sign * np.cross(self._roll_axis(), n)
            nt = np.linalg.norm(tangent)
            tangent = tangent / nt if nt > 1e-9 else np.array([0.0, 0.0, sign])
            return self.P[i].copy(), force, radius, length / speed, tangent * speed
        if cls in (UP, DOWN, IN, OUT):
            i = self._pick(self._face(-self._dir(cls)) * self._mid_x(0.01))
            drift = r.normal(0.0, s.drift_m_s, 3)
            drift -= (drift @ self.normals[i]) * self.normals[i]
            return self.P[i].copy(), force, radius, r.uniform(*s.press_s), drift
        raise ValueError(f"class {cls} has no touch (null is the absence of touch)")

    def reaction_s(self) -> float:
        """Draw this prompt's reaction time (s)."""
        return float(self.rng.uniform(*self.style.reaction_s))

    def perform(self, cls: int) -> None:
        """Start the touch of class ``cls`` on the skin now (``skin.press``)."""
        c, force, radius, dur, vel = self.touch_plan(int(cls))
        self.skin.press(tuple(c), force, radius, dur, tuple(vel))
        self.touches += 1


class SkinTouchCorrector:
    """The teacher correcting an execution through the skin (demo, integration tests).

    ``step(t_ns, q)`` once per control cycle: at the check moments (fractions of
    ``duration_s``) the pose error to ``aim`` picks the best class and the touch is performed;
    the next check waits until the touch is over. The error is that of the hand now, or, with
    ``policy`` (anything with ``predict(tau) -> (mu, Sigma)``), that of where the execution is
    heading: the hand plus the policy's remaining motion ``mu(T) - mu(t)``. A press lasts about
    as many skin frames as 60 % of the error needs steps (``step_m`` per frame at
    ``rate_hz``), between 0.3 and 2.5 s. ``model`` needs ``fk(q)`` and ``forearm_rotation(q)``.
    """

    def __init__(self, teacher: SkinTeacher, aim: np.ndarray, model: Any, duration_s: float,
                 checks: tuple[float, ...] = (0.3, 0.45, 0.6, 0.75), step_m: float = 0.01,
                 step_rad: float = 0.05, accept_m: float = 0.01, accept_rad: float = 0.1,
                 side: str = "right", policy: Any = None, rate_hz: float = 10.0) -> None:
        self.policy = policy
        self.rate_hz = rate_hz
        self._t = 0.0
        self._err = np.zeros(6)
        self.teacher = teacher
        self.aim = np.asarray(aim, dtype=float)
        self.model = model
        self.duration_s = duration_s
        self._checks = sorted(checks)
        self.step_m, self.step_rad = step_m, step_rad
        self.accept_m, self.accept_rad = accept_m, accept_rad
        self.side = side
        self._t0: int | None = None
        self._busy_until = -1.0
        self.corrections: list[int] = []

    def best_class(self, q: np.ndarray) -> int:
        """The class whose increment (normalised by the steps) best matches the pose error."""
        from tpc_hw.control.mapping import skin_class_increment
        from tpc_hw.sim_backends.lab.teacher import pose_error6

        pose = np.asarray(self.model.fk(q), dtype=float)
        if self.policy is not None:
            mu_t = np.asarray(self.policy.predict(min(self._t, self.duration_s))[0])
            mu_end = np.asarray(self.policy.predict(self.duration_s)[0])
            pose[:3] += mu_end[:3] - mu_t[:3]
            pose[3:] = mu_end[3:] / np.linalg.norm(mu_end[3:])  # the orientation it ends in
        err = pose_error6(self.aim, pose)
        self._err = err
        scale = np.r_[np.full(3, 1.0 / self.step_m), np.full(3, 1.0 / self.step_rad)]
        if (np.linalg.norm(err[:3]) <= self.accept_m
                and np.linalg.norm(err[3:]) <= self.accept_rad):
            return NULL
        R = self.model.forearm_rotation(q)
        e = err * scale
        scores = [float(skin_class_increment(c, R, self.step_m, self.step_rad, self.side) * scale
                        @ e) for c in range(8)]
        return int(np.argmax(scores))

    def satisfied(self, pose: np.ndarray) -> bool:
        """Whether the teacher is content with where the hand ended (``pose`` (7,), root): within
        :data:`~tpc_hw.sim_backends.lab.teacher.SATISFIED_FACTOR` times the acceptance of the aim,
        as for the touchpads' teacher (an execution that went wrong is not taught with)."""
        from tpc_hw.sim_backends.lab.teacher import content_with

        return content_with(self.aim, pose, self.accept_m, self.accept_rad)

    def step(self, t_ns: int, q: np.ndarray) -> None:
        if self._t0 is None:
            self._t0 = t_ns
        t = (t_ns - self._t0) * 1e-9
        if t < self._busy_until or not self._checks or t < self._checks[0] * self.duration_s:
            return
        self._checks.pop(0)
        self._t = t
        cls = self.best_class(q)
        if cls == NULL:
            return
        c, force, radius, dur, vel = self.teacher.touch_plan(cls)
        if cls in (UP, DOWN, IN, OUT):
            from tpc_hw.control.mapping import skin_class_increment

            d = skin_class_increment(cls, self.model.forearm_rotation(q), 1.0, 0.0, self.side)
            # a careful teacher asks for ~60 % of the error per touch (the movement runs
            # ell frames late and continues a little after the release)
            frames = 0.6 * abs(float(d[:3] @ self._err[:3])) / self.step_m
            dur = float(np.clip(frames / self.rate_hz, 0.3, 2.5))
        self.teacher.skin.press(tuple(c), force, radius, dur, tuple(vel))
        self.corrections.append(cls)
        self._busy_until = t + dur + 0.3


class SkinTeacherInTheLoop:
    """CorrectionSource for demos: the sim teacher touches the skin, the skin source maps it.

    ``corrector``: a :class:`SkinTouchCorrector`; ``source``: a
    :class:`tpc_hw.tactile.source.SkinCorrectionSource` on the same skin. Each cycle the teacher
    acts first, then the classifier and M turn what the skin measured into ``delta_eps``.
    """

    def __init__(self, corrector: SkinTouchCorrector, source: Any) -> None:
        self.corrector = corrector
        self.source = source
        self.skin = source.skin
        self.technique = source.technique  # declared as the wrapped source's
        self.device = source.device

    @property
    def touching(self) -> bool:
        return bool(self.source.touching)

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        self.corrector.step(t_ns, q)
        return self.source.correction(t_ns, q, pose)
