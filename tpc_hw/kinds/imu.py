"""The ``"imu"`` kind: three IMUs on the human arm (upper arm, forearm, hand).

Protocol :class:`~tpc_hw.interfaces.ImuArray`, sample :class:`~tpc_hw.samples.ImuFrame`; the
empty sample has NaN quaternions, accelerations and rates and counters -1 (none received).
"""

from __future__ import annotations

from tpc_hw.interfaces import ImuArray
from tpc_hw.kinds.base import STR, Field, Kind, register_kind
from tpc_hw.samples import IMU_SEGMENTS, ImuFrame

IMU = register_kind(Kind(
    name="imu",
    protocol=ImuArray,
    sample_type=ImuFrame,
    fields=(
        Field("quat", "<f8", ("s", 4), "", "unit quaternion wxyz, sensor in the IMU world frame"),
        Field("acc", "<f8", ("s", 3), "m/s^2", "sensor frame"),
        Field("gyro", "<f8", ("s", 3), "rad/s", "sensor frame"),
        Field("counter", "<i8", ("s",), "", "device packet counter", fill=-1),
        Field("segments", STR, ("s",), "", "segment names", fill=IMU_SEGMENTS),
    ),
    code=3,
    default_sizes={"s": len(IMU_SEGMENTS)},
    doc="XSens IMUs on the teacher's arm",
))
