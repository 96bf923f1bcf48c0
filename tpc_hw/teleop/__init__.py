"""Teleoperation, the demonstration modality: three IMUs (upper arm, forearm, hand) -> human
arm joint angles (:mod:`.human_arm`, N-pose calibration) -> iCub arm joint targets
(:mod:`.retarget`); :mod:`.drift` follows the differential heading drift of the forearm and
hand IMUs from the elbow and wrist constraints.
"""

from tpc_hw.teleop.drift import HeadingDriftObserver
from tpc_hw.teleop.human_arm import ANGLE_NAMES, HumanArm, NPoseCalibration
from tpc_hw.teleop.retarget import Retargeting

__all__ = ["ANGLE_NAMES", "HeadingDriftObserver", "HumanArm", "NPoseCalibration", "Retargeting"]
