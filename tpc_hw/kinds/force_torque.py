"""The fifth device kind, ``"ft"``: the iCub upper-arm 6-axis force/torque sensor.

Frame: the sensor frame of the icub-models URDF (iCub v2.5): the link ``r_arm_ft`` (``l_arm_ft``
for the left arm), which the URDF's ``<sensor name="r_arm_ft" type="force_torque">`` on the
fixed joint ``r_arm_ft_sensor`` (parent ``r_shoulder_3``, child ``r_upper_arm``) measures in
(``<frame>child</frame>``: the ``r_upper_arm`` frame, same origin and axes as ``r_arm_ft``).
Direction ``child_to_parent``: the wrench that the arm below the sensor (upper arm, forearm,
hand and whatever touches them) exerts on the shoulder. So a still arm reads its own weight
below the sensor (about 19 N on the iCub v2.5 model) plus the mounting offset; a push on the
forearm adds the push's force and its moment about the sensor origin.

:class:`WrenchFrame`: ``force`` float64 (3,) N and ``torque`` float64 (3,) N·m about the sensor
origin, both in the sensor axes, order Fx Fy Fz / Tx Ty Tz (the order of the iCub
``analog:o`` vector); ``frame`` the sensor frame name. Until the first reading both are NaN
and the status is WAITING_FOR_FIRST_READ; a reading with a missing component is never OK.

:class:`ForceTorque` backends (``sim.ft``, ``icub.yarp_ft``) subtract their offset (see
:meth:`ForceTorque.calibrate_offset`) from every reading; the offset starts at zero.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tpc_hw._fast_init import fast_init
from tpc_hw.interfaces import Lifecycle
from tpc_hw.kinds.base import STR, Field, Kind, register_kind
from tpc_hw.samples import Stamp

FT_FRAMES: dict[str, str] = {"right": "r_arm_ft", "left": "l_arm_ft"}
"""Sensor frame of the upper-arm FT sensor in the icub-models URDF, per arm."""

FT_SENSOR_JOINTS: dict[str, str] = {"right": "r_arm_ft_sensor", "left": "l_arm_ft_sensor"}
"""The fixed URDF joint the sensor sits on (parent ``*_shoulder_3``, child ``*_upper_arm``)."""

AXES: tuple[str, ...] = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")


@fast_init
@dataclass(frozen=True, slots=True)
class WrenchFrame:
    """One reading of a 6-axis FT sensor (module docstring for frame and direction).

    ``force``: float64 (3,), N. ``torque``: float64 (3,), N·m about the sensor origin. Both in
    the axes of ``frame`` (a URDF frame name, e.g. ``r_arm_ft``).
    """

    stamp: Stamp
    force: np.ndarray
    torque: np.ndarray
    frame: str = ""

    @property
    def wrench(self) -> np.ndarray:
        """``[Fx, Fy, Fz, Tx, Ty, Tz]`` (6,), N and N·m."""
        return np.concatenate([self.force, self.torque])


@runtime_checkable
class ForceTorque(Lifecycle, Protocol):
    """A 6-axis force/torque sensor (:class:`WrenchFrame` samples)."""

    @property
    def frame(self) -> str:
        """The sensor frame the wrench is expressed in (URDF frame name)."""
        ...

    @property
    def offset(self) -> np.ndarray:
        """The wrench (6,) subtracted from every raw reading (N, N·m; zeros until calibrated)."""
        ...

    def read(self) -> WrenchFrame: ...

    def read_latest(self, max_age_s: float) -> WrenchFrame: ...

    def calibrate_offset(self, duration_s: float = 1.0) -> np.ndarray:
        """Average the raw wrench over ``duration_s`` (the arm must be still and untouched) and
        use it as the new offset; returns it. Raises (keeping the old offset) when no OK sample
        arrives, or ValueError for a duration outside (0, 600] s."""
        ...


class OffsetWrench:
    """What every :class:`ForceTorque` backend shares: the sensor ``frame``, the ``offset``
    (6,) N, N·m it subtracts, and the checks before an offset calibration. A backend sets
    ``_frame`` and ``_offset`` and calls :meth:`_check_calibration` first."""

    _frame: str
    _offset: np.ndarray

    @property
    def frame(self) -> str:
        return self._frame

    @property
    def offset(self) -> np.ndarray:
        return self._offset.copy()

    def _check_calibration(self, duration_s: float) -> None:
        from tpc_hw.errors import LifecycleError
        from tpc_hw.interfaces import State

        if not (0 < duration_s <= 600):
            raise ValueError(f"calibration duration must be in (0, 600] s, got {duration_s}")
        self._require_open("calibrate_offset")  # type: ignore[attr-defined]
        if self.state is State.ERROR:  # type: ignore[attr-defined]
            raise LifecycleError(f"{self.name}: calibrate_offset() refused: "  # type: ignore[attr-defined]
                                 "device in ERROR")


def wrench_frame(stamp: Stamp, wrench: np.ndarray, frame: str) -> WrenchFrame:
    """A :class:`WrenchFrame` from a (6,) vector ``[F, T]``."""
    w = np.asarray(wrench, dtype=float).reshape(6)
    return WrenchFrame(stamp, w[:3].copy(), w[3:].copy(), frame)


def empty_wrench(stamp: Stamp, sizes: Mapping[str, int] | None = None,
                 frame: str = "") -> WrenchFrame:
    """The WAITING_FOR_FIRST_READ sample: NaN force and torque."""
    return WrenchFrame(stamp, np.full(3, np.nan), np.full(3, np.nan), frame)


FT = register_kind(Kind(
    name="ft",
    protocol=ForceTorque,
    sample_type=WrenchFrame,
    fields=(
        Field("force", "<f8", (3,), "N", "Fx Fy Fz in the sensor frame"),
        Field("torque", "<f8", (3,), "N.m", "Tx Ty Tz about the sensor origin"),
        Field("frame", STR, (1,), "", "sensor frame name (URDF), one string"),
    ),
    merge="latest",
    code=5,
    properties={
        "frame": Field("frame", STR, (1,), "", "sensor frame name (URDF)"),
        "offset": Field("offset", "<f8", (6,), "N, N.m", "wrench subtracted", fill=0.0),
    },
    methods={"calibrate_offset": "(duration_s: float) -> ndarray[6]"},
    empty_factory=empty_wrench,
    identity={"frame": "frame"},
    doc="iCub upper-arm 6-axis force/torque sensor",
))
