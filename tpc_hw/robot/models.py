"""Robot models an arm device can name in a rig, and the one way to build its kinematics.

A rig chooses the robot model per arm device (``[devices.right_arm] model = "icub-v2.5"``).
The value is a key of :data:`ROBOT_MODELS` or the name of any full-body robot that the installed
``icub-models`` ships (``icub_models.get_robot_names()``, e.g. ``"iCubGenova03"``): a second
robot is a rig change, not a code change. The side (``right``/``left``) is the device's own.

A :class:`RobotModel` says which URDF to load, the arm joints in control-board order and the
default limits of one side (:meth:`RobotModel.default_limits`, with their sources). Backends that
know better (a YARP control board reports its own position limits, a remote daemon forwards its
device's) expose their own ``limits``; :func:`arm_model_for` builds the
:class:`~tpc_hw.robot.kinematics.ArmModel` of a device with ``limits=device.limits``, so the IK
(which reads ``model.limits``), the safety supervisor, the smoother and the teleoperation
retargeting (which read ``arm.limits``) all use the same numbers.

Only the iCub 7-DoF arm joints (:data:`tpc_hw.robot.limits.ARM_JOINTS`) are described: every
icub-models robot names them the same way. Models without a per-robot limits file in this project
use the iCub v2.5 defaults of :func:`~tpc_hw.robot.limits.icub_arm_limits`; their ``sources``
say so (load the robot's own ``robots-configuration`` file, or let the control board report it).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from tpc_hw.robot.limits import ARM_JOINTS, Side, icub_arm_limits, side_prefix
from tpc_hw.samples import JointLimits

DEFAULT_MODEL = "icub-v2.5"
"""The model of an arm device whose rig names none (the iCub v2.5 of the seed papers)."""


@dataclass(frozen=True)
class RobotModel:
    """One robot an arm device can be: its URDF, its arm joints, its default limits.

    ``name``: the rig value. ``urdf_robot``: the ``icub-models`` robot name
    (``icub_models.get_model_file(urdf_robot)``). ``arm_joints``: joint names without the side
    prefix, control-board order. ``limits_note``: appended to the default limits' sources.
    """

    name: str
    urdf_robot: str
    description: str = ""
    arm_joints: tuple[str, ...] = ARM_JOINTS
    limits_note: str = ""

    @property
    def n_joints(self) -> int:
        """Joints of one arm (the length of every joint vector of this model)."""
        return len(self.arm_joints)

    def urdf_path(self) -> str:
        """Path of the model's URDF in the installed icub-models."""
        import icub_models

        return str(icub_models.get_model_file(self.urdf_robot))

    def joint_names(self, side: Side) -> tuple[str, ...]:
        """URDF joint names of one arm, e.g. ``r_shoulder_pitch`` ... (control-board order)."""
        p = side_prefix(side)
        return tuple(f"{p}_{j}" for j in self.arm_joints)

    def default_limits(self, side: Side) -> JointLimits:
        """Limits of one arm (rad, rad/s, rad/s^2, rad/s^3) with where each number comes from."""
        lim = icub_arm_limits(side)
        if lim.names != self.joint_names(side):  # a descriptor with other joints needs its own
            raise ValueError(f"{self.name}: no default limits for joints {self.joint_names(side)}")
        if self.limits_note:
            lim = dataclasses.replace(
                lim, sources=tuple(f"{s} [{self.limits_note}]" for s in lim.sources)
            )
        return lim


ROBOT_MODELS: dict[str, RobotModel] = {
    "icub-v2.5": RobotModel(
        "icub-v2.5",
        "iCubGazeboV2_5",
        "iCub v2.5 (icub-models iCubGazeboV2_5; the limits' own model)",
    ),
}
"""Named models. Any other icub-models robot is reachable by its icub-models name."""


@functools.lru_cache(maxsize=1)
def _icub_models_robots() -> frozenset[str]:
    import icub_models

    return frozenset(icub_models.get_robot_names())


def model_names() -> list[str]:
    """Every value a rig may give ``model``: the named models, then the icub-models robots."""
    return [*ROBOT_MODELS, *sorted(_icub_models_robots() - set(ROBOT_MODELS))]


def robot_model(name: str) -> RobotModel:
    """The model called ``name`` (a :data:`ROBOT_MODELS` key or an icub-models robot name).

    ValueError naming the choices for anything else.
    """
    if name in ROBOT_MODELS:
        return ROBOT_MODELS[name]
    for m in ROBOT_MODELS.values():
        if m.urdf_robot == name:
            return m
    if name in _icub_models_robots():
        return RobotModel(
            name,
            name,
            f"icub-models {name}",
            limits_note=f"iCub v2.5 defaults used for {name}; its own limits are the board's",
        )
    raise ValueError(f"unknown robot model {name!r}; expected one of: {', '.join(model_names())}")


def device_side(device: Any) -> Side:
    """The side of an arm device: its config's ``side``, else its joint names' prefix."""
    side = getattr(getattr(device, "config", None), "side", None)
    if side in ("right", "left"):
        return side  # type: ignore[return-value]
    names = tuple(device.joint_names)
    for s, p in (("right", "r_"), ("left", "l_")):
        if names and all(n.startswith(p) for n in names):
            return s  # type: ignore[return-value]
    raise ValueError(f"{getattr(device, 'name', device)!r}: cannot tell the side from {names}")


def device_model(device: Any) -> RobotModel:
    """The robot model an arm device reports (``model_name``), :data:`DEFAULT_MODEL` if none."""
    return robot_model(getattr(device, "model_name", None) or DEFAULT_MODEL)


def arm_model_for(
    device: Any,
    torso_q: tuple[float, float, float] = (0.0, 0.0, 0.0),
    *,
    ee_frame: str | None = None,
) -> Any:
    """The :class:`~tpc_hw.robot.kinematics.ArmModel` of an (open) arm device.

    Its URDF is the device's model, its side the device's and its limits ``device.limits``
    (the one set every controller reads). ValueError if the device's joints are not the model's
    (e.g. a remote arm not yet opened reports none).
    """
    from tpc_hw.robot.kinematics import ArmModel

    rm = device_model(device)
    side = device_side(device)
    limits: JointLimits = device.limits
    want = rm.joint_names(side)
    if tuple(limits.names) != want:
        raise ValueError(
            f"{getattr(device, 'name', device)!r}: limits name joints {tuple(limits.names)}, "
            f"model {rm.name} has {want} (is the device open?)"
        )
    return ArmModel(side, torso_q, robot=rm.urdf_robot, ee_frame=ee_frame, limits=limits)


def _limits_of(user: Any) -> JointLimits | None:
    for obj in (user, getattr(user, "model", None)):
        lim = getattr(obj, "limits", None)
        if isinstance(lim, JointLimits):
            return lim
    return None


def check_one_limits(arm: Any, *users: Any) -> None:
    """ValueError unless every user (a kinematics model, an IK, ...) that carries joint limits
    (``.limits`` or ``.model.limits``) carries the arm's own, number for number.

    The loops call this so that the IK never plans inside limits other than those the safety
    supervisor clamps with; build the model with :func:`arm_model_for`.
    """
    own: JointLimits = arm.limits
    keys = ("q_min", "q_max", "dq_max", "ddq_max", "dddq_max")
    for user in users:
        lim = _limits_of(user)
        if lim is None or lim is own:
            continue
        same = all(
            np.shape(getattr(lim, k)) == np.shape(getattr(own, k))
            and np.array_equal(getattr(lim, k), getattr(own, k))
            for k in keys
        )
        if not same:
            raise ValueError(
                f"{type(user).__name__} has joint limits other than arm "
                f"{getattr(arm, 'name', '')!r}'s ({lim.sources or 'no sources'} vs "
                f"{own.sources or 'no sources'}); build it with tpc_hw.robot.models.arm_model_for"
            )
