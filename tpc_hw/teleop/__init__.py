"""Teleoperation, the demonstration modality: three IMUs (upper arm, forearm, hand) -> human arm
joint angles (:mod:`.human_arm`, N-pose calibration) -> iCub arm joint targets (:mod:`.retarget`).
"""

from tpc_hw.teleop.human_arm import ANGLE_NAMES, HumanArm, NPoseCalibration
from tpc_hw.teleop.retarget import Retargeting

__all__ = ["ANGLE_NAMES", "HumanArm", "NPoseCalibration", "Retargeting"]
