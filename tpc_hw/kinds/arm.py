"""The ``"arm"`` kind: one iCub arm's joints, and the one arm command check.

Protocol :class:`ArmJoints`, sample :class:`JointState` (both defined here, importable from
:mod:`tpc_hw.interfaces` and :mod:`tpc_hw.samples` as before)
(``q`` rad, ``dq`` rad/s, ``names``); the empty sample has NaN ``q``/``dq``.

Refusal (the same on every arm backend: ``sim.arm``, ``icub.yarp``, ``remote``, ``replay``):
:func:`checked_command` is called by every ``send_velocity``/``send_position`` after the
lifecycle check. A command that is not a float vector of shape ``(n,)`` (n = the arm's joint
count), holds a NaN or an infinity, or lies beyond the limits (``|dq| > dq_max``, ``q`` outside
``[q_min, q_max]``) raises :class:`~tpc_hw.errors.LimitViolationError` (a ValueError too),
naming the joint, and **stops the arm** first (zero velocity from where it is; it stays ACTIVE,
so the next valid command moves it again). Nothing of the refused command is sent. A command to
an arm that is not ACTIVE raises LifecycleError before any check.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tpc_hw._fast_init import fast_init
from tpc_hw.errors import DeviceError, LimitViolationError
from tpc_hw.interfaces import Lifecycle
from tpc_hw.kinds.base import STR, Field, Kind, register_kind
from tpc_hw.samples import JointLimits, Stamp


@fast_init
@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint state: ``q`` rad, ``dq`` rad/s, float64 (n,), order ``names``."""

    stamp: Stamp
    q: np.ndarray
    dq: np.ndarray
    names: tuple[str, ...] = field(default=())


@runtime_checkable
class ArmJoints(Lifecycle, Protocol):
    """One 7-DoF iCub arm.

    Commands are streams: each call replaces the previous target. Commands raise
    LifecycleError unless ACTIVE. Every backend then runs the one check of
    :func:`tpc_hw.kinds.arm.checked_command`: a command not of shape ``(n,)``, not finite, or
    beyond the limits raises LimitViolationError (a ValueError) and stops the arm (it stays
    ACTIVE; nothing of the refused command is sent). The backend also runs its own watchdog
    (no command within ``watchdog_s`` -> zero velocity).
    """

    @property
    def joint_names(self) -> tuple[str, ...]: ...

    @property
    def limits(self) -> JointLimits: ...

    @property
    def watchdog_s(self) -> float: ...

    def read(self) -> JointState: ...

    def read_latest(self, max_age_s: float) -> JointState: ...

    def send_velocity(self, dq: np.ndarray) -> None:
        """Joint velocity target, rad/s, shape (7,)."""
        ...

    def send_position(self, q: np.ndarray) -> None:
        """Joint position target (position-direct stream), rad, shape (7,)."""
        ...

    def stop(self) -> None:
        """Zero velocity now (allowed in any open state)."""
        ...


COMMANDS = ("velocity", "position")
DQ_TOLERANCE = 1e-9
"""Relative slack on ``dq_max`` so a velocity computed as exactly the limit passes."""


def check_command(name: str, command: str, values: Any, limits: JointLimits) -> np.ndarray:
    """The command as a float64 (n,) array, or LimitViolationError (no side effect)."""
    if command not in COMMANDS:
        raise LimitViolationError(f"{name}: unknown arm command {command!r}")
    n = len(limits.q_min)
    try:
        v = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LimitViolationError(f"{name}: send_{command} needs {n} numbers: {exc}") from None
    if v.shape != (n,):
        raise LimitViolationError(f"{name}: send_{command} needs shape ({n},), got {v.shape}")
    vl = v.tolist()  # plain floats: the same tests as numpy's, without ~6 array round trips
    if not all(map(math.isfinite, vl)):
        j = next(i for i, x in enumerate(vl) if not math.isfinite(x))
        raise LimitViolationError(f"{name}: send_{command}: joint {_joint(limits, j)} value "
                                  f"{v[j]!r} is not finite")
    if command == "velocity":
        top = limits.dq_max.tolist()
        bad = [abs(x) > m * (1 + DQ_TOLERANCE) for x, m in zip(vl, top, strict=True)]
        what = "beyond dq_max"
    else:
        bad = [x < lo or x > hi
               for x, lo, hi in zip(vl, limits.q_min.tolist(), limits.q_max.tolist(), strict=True)]
        what = "outside [q_min, q_max]"
    if any(bad):
        j = bad.index(True)
        raise LimitViolationError(f"{name}: send_{command}: joint {_joint(limits, j)} value "
                                  f"{v[j]:.4g} {what}")
    return v


def _joint(limits: JointLimits, j: int) -> str:
    return limits.names[j] if j < len(limits.names) else str(j)


def checked_command(device: Any, command: str, values: Any) -> np.ndarray:
    """:func:`check_command` against ``device.limits``; on refusal stop ``device`` (best
    effort) and raise, with "arm stopped" in the message."""
    try:
        return check_command(device.name, command, values, device.limits)
    except LimitViolationError as exc:
        with contextlib.suppress(DeviceError):
            device.stop()
        raise LimitViolationError(f"{exc}; arm stopped") from None


def _check_names(values: dict, sizes: dict) -> None:
    names = values.get("names")
    if names and len(names) != sizes.get("j"):
        raise ValueError("JointState: names do not match the joint count")


JOINT_STATE_FIELDS = (
    Field("q", "<f8", ("j",), "rad", "measured joint positions"),
    Field("dq", "<f8", ("j",), "rad/s", "measured joint velocities"),
    Field("names", STR, (None,), "", "joint names (empty or one per joint)", fill=()),
)
"""The codec fields of :class:`~tpc_hw.samples.JointState` (wire order)."""

ARM = register_kind(Kind("arm", ArmJoints, JointState, JOINT_STATE_FIELDS, code=4,
                        default_sizes={"j": 0}, validate_command=check_command,
                        check=_check_names, identity={"names": "joint_names"},
                        doc="iCub arm joints (7-DoF)"))
