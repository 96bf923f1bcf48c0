"""The ROBOSKIN skin as a TPC correction source: classifier -> mapping M -> ``delta_eps``.

Implements :class:`tpc_hw.control.sources.CorrectionSource`. Every control cycle
:meth:`SkinCorrectionSource.correction` reads the skin (non-blocking). When the skin has a new
frame (10 Hz in 003, whatever the loop rate, 100 Hz to 1 kHz), the frame goes through the online
classifier (mask -> features -> SOM -> prediction bias); the label it returns is the one to
execute now, i.e. the biased prediction of ``ell`` frames ago (003 §3.3: "the execution of the
movement associated with a predicted label thus operates with a delay of l timesteps").

A movement label becomes a Cartesian step in the root frame,
:func:`tpc_hw.control.mapping.skin_class_increment` (forearm frame rotated by
``ArmModel.forearm_rotation(q)``), spread over the skin period: each control cycle returns the
fraction ``dt / skin_period`` of it, so the hand moves at ``step_m`` (``step_rad``) per skin
frame, smoothly, at any loop rate. The 6-D step becomes the 7-D pose increment
``[dx, dy, dz, dqw, dqx, dqy, dqz]``: the rotation is applied on the left (root frame) of the
target's quaternion and the increment is the difference of the quaternions, as the loop adds
increments component-wise and renormalises.

``touching`` is True while the skin shows a contact (some valid taxel above its rest level by
``contact_threshold``) or a movement label is being executed. A stale skin raises
:class:`~tpc_hw.errors.StaleDataError` (the loop holds the arm).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from tpc_hw.tactile.classifier import NULL, SkinClassifier


def _quat_left_multiply(rotvec: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """Quaternion (wxyz) of ``exp(rotvec) * q``: ``q`` turned by ``rotvec`` in the root frame."""
    r = Rotation.from_rotvec(rotvec) * Rotation.from_quat(np.asarray(q_wxyz)[[1, 2, 3, 0]])
    out = r.as_quat()[[3, 0, 1, 2]]
    return out if float(out @ q_wxyz) >= 0 else -out


class SkinCorrectionSource:
    """Skin classifier + mapping M as a :class:`~tpc_hw.control.sources.CorrectionSource`.

    ``skin``: an opened :class:`~tpc_hw.interfaces.TactileSkin`. ``classifier``: a trained
    :class:`SkinClassifier`. ``model``: anything with ``forearm_rotation(q) -> (3, 3)``
    (``tpc_hw.robot.kinematics.ArmModel``). ``step_m`` / ``step_rad``: motion per skin frame of a
    movement label. ``skin_period_s``: expected skin period (003: 0.1 s).
    """

    technique = "skin_correction"
    """The label of the rows it produces (declared, see :mod:`tpc_hw.control.sources`)."""

    @property
    def device(self) -> Any:
        """The skin it reads."""
        return self.skin

    def __init__(self, skin: Any, classifier: SkinClassifier, model: Any, *,
                 step_m: float = 0.002, step_rad: float = 0.01, skin_period_s: float = 0.1,
                 max_age_s: float = 0.5, contact_threshold: float = 12.0,
                 side: str | None = None) -> None:
        self.skin = skin
        self.classifier = classifier
        self.online = classifier.online()
        self.model = model
        self.step_m = float(step_m)
        self.step_rad = float(step_rad)
        self.skin_period_s = float(skin_period_s)
        self.max_age_s = float(max_age_s)
        self.contact_threshold = float(contact_threshold)
        self.side = side or getattr(model, "side", "right")
        self._seq: int | None = None
        self._label: int = NULL
        self._last_ns: int | None = None
        self._next_frame_ns: int | None = None
        self._rest: np.ndarray | None = None
        self._contact = False
        self.labels: list[tuple[int, int, int | None]] = []
        """History ``(t_ns, som_label, executed_label)`` of every classified frame."""

    @property
    def touching(self) -> bool:
        return self._contact or self._label != NULL

    @property
    def label(self) -> int:
        """The movement label being executed (8 = null)."""
        return self._label

    def _classify(self, t_ns: int) -> None:
        f = self.skin.read_latest(self.max_age_s)
        if f.stamp.seq == self._seq:
            return
        if self._seq is None or self._next_frame_ns is None or t_ns >= self._next_frame_ns:
            self._seq = f.stamp.seq
            self._next_frame_ns = t_ns + round(self.skin_period_s * 1e9 * 0.95)
            raw = np.asarray(f.raw)
            valid = np.asarray(f.valid, dtype=bool)
            som, executed = self.online.step(raw, valid)
            self._label = NULL if executed is None else int(executed)
            a = 255.0 - raw.astype(np.float64)
            if self._rest is None:
                self._rest = a.copy()
            active = (a - self._rest)[valid]
            self._contact = bool(active.size and active.max() > self.contact_threshold)
            if not self._contact:  # follow slow drift while untouched
                self._rest = 0.95 * self._rest + 0.05 * a
            self.labels.append((t_ns, som, executed))

    def increment6(self, q: np.ndarray, label: int | None = None) -> np.ndarray:
        """Root-frame step (6,) ``[m, m, m, rad, rad, rad]`` of ``label`` (default: current)."""
        from tpc_hw.control.mapping import skin_class_increment

        lab = self._label if label is None else int(label)
        R = self.model.forearm_rotation(np.asarray(q, dtype=float))
        return skin_class_increment(lab, R, self.step_m, self.step_rad, self.side)

    def correction(self, t_ns: int, q: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        """``delta_eps`` (7,) for this control cycle, or None when no movement label runs."""
        last = self._last_ns if self._last_ns is not None else t_ns
        self._last_ns = t_ns
        self._classify(t_ns)
        if self._label == NULL:
            return None
        frac = min(1.0, max(0.0, (t_ns - last) * 1e-9 / self.skin_period_s))
        if frac <= 0.0:
            return None
        inc = self.increment6(q) * frac
        pose = np.asarray(pose, dtype=float)
        out = np.zeros(7)
        out[:3] = inc[:3]
        if np.any(inc[3:]):
            q0 = pose[3:7] / np.linalg.norm(pose[3:7])
            out[3:7] = _quat_left_multiply(inc[3:], q0) - q0
        return out
