"""ROBOSKIN (iCub capacitive skin) over CAN: codec, board configuration, drift compensation,
the ``roboskin.can`` driver and log replay."""

from tpc_hw.drivers.roboskin.codec import SkinDecoder, TriangleUpdate
from tpc_hw.drivers.roboskin.config import BoardConfig, CompensationConfig
from tpc_hw.drivers.roboskin.driver import RoboskinCan, RoboskinCanConfig

__all__ = [
    "BoardConfig",
    "CompensationConfig",
    "RoboskinCan",
    "RoboskinCanConfig",
    "SkinDecoder",
    "TriangleUpdate",
]
