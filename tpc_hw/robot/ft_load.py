"""Quasi-static load on the iCub upper-arm FT sensor: gravity of the arm below it and point forces.

Model: the icub-models URDF (default ``iCubGazeboV2_5``) parsed by pinocchio, the torso at
``torso_q`` and every joint outside the arm at zero, gravity ``(0, 0, -9.81)`` m/s^2 in
``root_link`` (z up). The sensor (fixed joint ``r_arm_ft_sensor``, frame ``r_arm_ft``,
:mod:`tpc_hw.kinds.force_torque`) measures the wrench the subtree below it exerts on the
shoulder (``child_to_parent``): for a still arm the weight ``m g`` of that subtree applied at
its centre of mass, and for a force ``f`` applied on the arm at ``p`` the force ``f`` with the
moment ``(p - o) x f`` about the sensor origin ``o``; both are returned in the sensor axes.
Velocity-dependent (inertial) loads are neglected: the TPC arm moves at a few cm/s.

The subtree is the ``r_upper_arm`` link plus every body from the elbow joint on. pinocchio
merges a link on a fixed joint into its parent body (``r_upper_arm`` into ``r_shoulder_3``) and
pinocchio 4 keeps no separate inertia for it, so that one link's ``<inertial>`` is read from the
URDF text with :mod:`xml.etree` (mass, centre of mass; the rotation of the inertia does not
matter for a static force).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from tpc_hw.kinds.force_torque import FT_FRAMES
from tpc_hw.robot.kinematics import DEFAULT_ROBOT, TORSO_JOINTS, urdf_path
from tpc_hw.robot.limits import arm_joint_names, side_prefix

GRAVITY = np.array([0.0, 0.0, -9.81])
"""m/s^2 in ``root_link`` (z up)."""


@functools.lru_cache(maxsize=4)
def _model(robot: str) -> tuple[pin.Model, str]:
    path = urdf_path(robot)
    return pin.buildModelFromUrdf(path), path


@functools.lru_cache(maxsize=8)
def _link_mass_com(path: str, link: str) -> tuple[float, np.ndarray]:
    """Mass (kg) and centre of mass (m, link frame) of one URDF link's ``<inertial>``."""
    root = ET.parse(path).getroot()
    for el in root.iter("link"):
        if el.get("name") == link:
            inertial = el.find("inertial")
            if inertial is None:
                return 0.0, np.zeros(3)
            mass = float(inertial.find("mass").get("value"))  # type: ignore[union-attr]
            origin = inertial.find("origin")
            xyz = origin.get("xyz", "0 0 0") if origin is not None else "0 0 0"
            return mass, np.array([float(v) for v in xyz.split()])
    raise ValueError(f"link {link!r} not in {path}")


class FtLoadModel:
    """Gravity and contact wrenches at one arm's FT sensor as functions of the arm's ``q``.

    ``q``: the 7 arm joints (rad, :func:`tpc_hw.robot.limits.arm_joint_names` order). Not
    thread-safe (one pinocchio Data); use one per thread.
    """

    def __init__(self, side: str = "right", robot: str = DEFAULT_ROBOT,
                 torso_q: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        model, path = _model(robot)
        self.model = model
        self.data = model.createData()
        self.side = side
        px = side_prefix(side) + "_"
        self.frame = FT_FRAMES[side]
        for name in (self.frame, f"{px}upper_arm"):
            if not model.existFrame(name):
                raise ValueError(f"{robot}: no frame {name!r} (FT sensor of the {side} arm)")
        self._sensor = model.getFrameId(self.frame)
        self._upper = model.getFrameId(f"{px}upper_arm")
        self._upper_mass, self._upper_com = _link_mass_com(path, f"{px}upper_arm")
        self._bodies = list(model.subtrees[model.getJointId(f"{px}elbow")])
        self._q = pin.neutral(model)
        self._idx_q = [model.joints[model.getJointId(n)].idx_q for n in arm_joint_names(side)]  # type: ignore[arg-type]
        if len(torso_q) != 3:
            raise ValueError(f"torso_q must have 3 values ({TORSO_JOINTS}), got {torso_q!r}")
        for name, v in zip(TORSO_JOINTS, torso_q, strict=True):
            self._q[model.joints[model.getJointId(name)].idx_q] = float(v)

    @property
    def mass_below_kg(self) -> float:
        """Mass of the arm below the sensor (kg)."""
        return self._upper_mass + sum(self.model.inertias[j].mass for j in self._bodies)

    def _fk(self, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q must be 7 finite joint angles (rad), got {q!r}")
        self._q[self._idx_q] = q
        pin.forwardKinematics(self.model, self.data, self._q)
        pin.updateFramePlacements(self.model, self.data)

    def frame_placement(self, q: np.ndarray, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """``(p (3,), R (3, 3))`` of a URDF frame in ``root_link`` at ``q``."""
        self._fk(q)
        fid = self.model.getFrameId(frame)
        if not self.model.existFrame(frame):
            raise ValueError(f"no frame {frame!r} in the model")
        m = self.data.oMf[fid]
        return m.translation.copy(), m.rotation.copy()

    def _to_sensor(self, f_world: np.ndarray, tau_world_about_o: np.ndarray) -> np.ndarray:
        R = self.data.oMf[self._sensor].rotation
        return np.concatenate([R.T @ f_world, R.T @ tau_world_about_o])

    def gravity_wrench(self, q: np.ndarray) -> np.ndarray:
        """``[F, T]`` (6,) the weight of the arm below the sensor puts on it, sensor axes."""
        self._fk(q)
        o = self.data.oMf[self._sensor].translation
        mu = self.data.oMf[self._upper]
        masses = [self._upper_mass]
        coms = [mu.act(self._upper_com)]
        for j in self._bodies:
            inertia = self.model.inertias[j]
            masses.append(inertia.mass)
            coms.append(self.data.oMi[j].act(inertia.lever))
        m = np.array(masses)
        c = (m[:, None] * np.array(coms)).sum(axis=0) / m.sum()
        f = m.sum() * GRAVITY
        return self._to_sensor(f, np.cross(c - o, f))

    def point_wrench(self, q: np.ndarray, points_world: np.ndarray,
                     forces_world: np.ndarray) -> np.ndarray:
        """``[F, T]`` (6,) of forces (K, 3) N applied on the arm at points (K, 3) m, both in
        ``root_link``, as the sensor measures them (sensor axes, moment about its origin)."""
        p = np.asarray(points_world, dtype=float).reshape(-1, 3)
        f = np.asarray(forces_world, dtype=float).reshape(-1, 3)
        if p.shape != f.shape:
            raise ValueError(f"points {p.shape} and forces {f.shape} differ in shape")
        self._fk(q)
        o = self.data.oMf[self._sensor].translation
        return self._to_sensor(f.sum(axis=0), np.cross(p - o, f).sum(axis=0))
