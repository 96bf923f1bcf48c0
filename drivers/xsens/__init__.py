"""XSens Motion Trackers over the Xbus serial protocol: frame codec, MTData2 and legacy MTData
decoders, message tables, one-MTi link and the three-IMU ``xsens.xbus`` driver."""

from tpc_hw.drivers.xsens.codec import XbusMessage, XbusParser, build_frame, parse_frame
from tpc_hw.drivers.xsens.driver import XsensXbus, XsensXbusConfig
from tpc_hw.drivers.xsens.mtdata2 import MtData2, decode_mtdata2

__all__ = [
    "MtData2",
    "XbusMessage",
    "XbusParser",
    "XsensXbus",
    "XsensXbusConfig",
    "build_frame",
    "decode_mtdata2",
    "parse_frame",
]
