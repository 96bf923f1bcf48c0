"""The ``"imu"`` kind: three IMUs on the human arm (upper arm, forearm, hand).

Protocol :class:`ImuArray`, sample :class:`ImuFrame` (both defined here, importable from
:mod:`tpc_hw.interfaces` and :mod:`tpc_hw.samples` as before); the
empty sample has NaN quaternions, accelerations and rates and counters -1 (none received).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tpc_hw._fast_init import fast_init
from tpc_hw.interfaces import Sensor
from tpc_hw.kinds.base import STR, Field, Kind, register_kind
from tpc_hw.samples import IMU_SEGMENTS, Stamp


@fast_init
@dataclass(frozen=True, slots=True)
class ImuFrame:
    """One reading of the three segment IMUs (order :data:`IMU_SEGMENTS`).

    ``quat``: float64 (3, 4), unit quaternion wxyz, sensor orientation in the IMU's world frame
    (ENU for XSens). ``acc``: (3, 3) m/s^2, sensor frame. ``gyro``: (3, 3) rad/s, sensor frame.
    ``counter``: int64 (3,), the device packet counter.
    """

    stamp: Stamp
    quat: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    counter: np.ndarray
    segments: tuple[str, ...] = IMU_SEGMENTS


IMU_FIELDS = (
    Field("quat", "<f8", ("s", 4), "", "unit quaternion wxyz, sensor in the IMU world frame"),
    Field("acc", "<f8", ("s", 3), "m/s^2", "sensor frame"),
    Field("gyro", "<f8", ("s", 3), "rad/s", "sensor frame"),
    Field("counter", "<i8", ("s",), "", "device packet counter", fill=-1),
    Field("segments", STR, ("s",), "", "segment names", fill=IMU_SEGMENTS),
)
"""The codec fields of :class:`ImuFrame` (wire order)."""


@runtime_checkable
class ImuArray(Sensor[ImuFrame], Protocol):
    """Three IMUs on the human arm (upper arm, forearm, hand)."""


IMU = register_kind(Kind("imu", ImuArray, ImuFrame, IMU_FIELDS, code=3,
                        default_sizes={"s": len(IMU_SEGMENTS)},
                        doc="XSens IMUs on the teacher's arm"))
