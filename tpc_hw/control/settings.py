"""Configuration of the control layer: the ``[control]`` table of a rig file.

Light on purpose (no ruckig, pinocchio or policy imports) because :mod:`tpc_hw.config` imports
it to parse every rig (``SECTIONS["control"]``). Example::

    [control.loop]
    rate_hz = 100.0
    mode = "refine"            # "refine" | "reuse"
    pause_while_correcting = true

    [control.safety]
    contact_speed_m_s = 0.25   # ISO 10218-1 reduced speed while the teacher touches the robot

    [control.touchpads]
    k_v = 1e-4                 # m per pixel

    [control.ft]               # the FT guard, when an FT sensor is mounted_on the arm
    force_n = 8.0              # largest |F| outside expected contact, N
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from tpc_hw.config import ranged
from tpc_hw.control.ft_guard import FtGuardConfig
from tpc_hw.control.mapping import TouchpadMappingConfig
from tpc_hw.control.safety import SafetyConfig


@dataclass(frozen=True)
class LoopConfig:
    """Parameters of :class:`TpcLoop` (the ``[control.loop]`` table of a rig)."""

    rate_hz: float = ranged(100.0, 1.0, 5000.0, "control rate, Hz")
    mode: Literal["refine", "reuse"] = field(
        default="refine", metadata={"choices": ("refine", "reuse")}
    )
    use_delta_lambda: bool = True
    lambda_max: float = ranged(2.0, 0.0, 1e3, "002 eq 2.5")
    pause_while_correcting: bool = False
    max_pause_s: float = ranged(30.0, 0.0, 3600.0, "total pause allowed per execution, s")
    settle_s: float = ranged(0.0, 0.0, 60.0, "extra time at the final pose, s")
    final_blend_s: float = ranged(
        1.0, 0.0, 60.0,
        "the final hold's record: its step (settling, late corrections) blended into this much "
        "of the recorded approach, s, and the last delta as far as the arm carried it out "
        "(0: neither; control/final_hold.py)",
    )
    max_age_s: float = ranged(0.05, 1e-4, 10.0, "older arm samples are stale, s")
    hold_timeout_s: float = ranged(1.0, 0.0, 600.0, "a hold this long ends the execution, s")
    smoothing_scale: float = ranged(1.0, 0.01, 1.0, "fraction of the joint limits ruckig uses")
    refine_scheme: Literal["wC", "heaviside"] = "wC"
    freeze_s: float = ranged(
        0.0, 0.0, 10.0,
        "a cycle this late (s) is a freeze: restart from the measured state (0: max(3 T, 20 ms))",
    )
    realtime_priority: int = ranged(
        0, 0, 99,
        "SCHED_FIFO priority of the loop thread, pinned to the last CPU, memory locked (0: off)",
    )
    precompute_gmr: bool = field(
        default=True,
        metadata={"doc": "GMR of the whole tau grid before the run (same values, less per cycle)"},
    )

    @property
    def follows_mean(self) -> bool:
        """Reuse corrects only executions that follow the regression mean (delta_lambda off)."""
        return self.mode == "reuse" or not self.use_delta_lambda


@dataclass(frozen=True)
class TeleopConfig:
    """Parameters of :class:`TeleopLoop` (the ``[control.teleop]`` table of a rig)."""

    rate_hz: float = ranged(100.0, 1.0, 5000.0, "control rate, Hz")
    max_age_s: float = ranged(0.1, 1e-4, 10.0, "older IMU / arm samples are stale, s")
    tracking_gain: float = ranged(5.0, 0.0, 100.0, "position feedback on the ruckig state, 1/s")
    smoothing_scale: float = ranged(0.5, 0.01, 1.0, "fraction of the joint limits ruckig uses")
    hold_timeout_s: float = ranged(1.0, 0.0, 600.0, "a hold this long ends the recording, s")
    first_sample_timeout_s: float = ranged(2.0, 0.0, 60.0, "wait for the first IMU sample, s")
    side: Literal["right", "left"] = field(default="right", metadata={"choices": ("right", "left")})


@dataclass(frozen=True)
class SkinMappingConfig:
    """Step of one skin class (003) when the skin drives the corrections."""

    step_m: float = ranged(0.002, 0.0, 0.1, "translation per classified cycle, m")
    step_rad: float = ranged(0.01, 0.0, 1.0, "rotation per classified cycle, rad")


@dataclass(frozen=True)
class ControlConfig:
    """The ``[control]`` section: loop, teleoperation, safety and mapping parameters."""

    loop: LoopConfig = field(default_factory=LoopConfig)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    touchpads: TouchpadMappingConfig = field(default_factory=TouchpadMappingConfig)
    skin: SkinMappingConfig = field(default_factory=SkinMappingConfig)
    ft: FtGuardConfig = field(default_factory=FtGuardConfig)
