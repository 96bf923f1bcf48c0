"""Control: touch mapping M, jerk-limited smoothing, safety, teleoperation and the TPC loop.

Modules (each with one job):

- :mod:`.sources`    the :class:`CorrectionSource` protocol (touchpads, skin, scripted)
- :mod:`.mapping`    touchpad matrix M (001/002 Sec 2.3) and skin class increments (003)
- :mod:`.smoothing`  ruckig wrapper: jerk-limited joint motion, reset from the measured state
- :mod:`.safety`     joint/Cartesian limits, contact speed cap, correction clamp, hold, e-stop
- :mod:`.loop`       :class:`TpcLoop`, Algorithm 1 of 002 on the device interfaces
- :mod:`.teleop`     :class:`TeleopLoop`, IMU teleoperation that records demonstrations
- :mod:`.rig_session` open a rig's devices by protocol on the rig's clock

Nothing is imported eagerly here so that ``tpc_hw.config`` can import the settings module
without pulling in pinocchio or ruckig.
"""

from importlib import import_module
from typing import Any

_EXPORTS: dict[str, str] = {
    "CorrectionSource": "sources",
    "ScriptedCorrection": "sources",
    "Nudge": "sources",
    "TouchpadCorrection": "mapping",
    "TouchpadMappingConfig": "mapping",
    "skin_class_increment": "mapping",
    "wrist_twist": "mapping",
    "increment_to_pose": "mapping",
    "JointSmoother": "smoothing",
    "SafetySupervisor": "safety",
    "SafetyConfig": "safety",
    "TpcLoop": "loop",
    "LoopResult": "loop",
    "LoopConfig": "settings",
    "TeleopConfig": "settings",
    "ControlConfig": "settings",
    "TeleopLoop": "teleop",
    "RigSession": "rig_session",
}


def __getattr__(name: str) -> Any:
    """Lazy access: ``from tpc_hw.control import TpcLoop`` imports only what it names."""
    if name in _EXPORTS:
        return getattr(import_module(f"tpc_hw.control.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'tpc_hw.control' has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
