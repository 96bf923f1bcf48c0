"""Correction sources declare their technique and their device; the loop reads the
declaration, never the class name or attribute names like ``.touchpads`` / ``.skin``."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.control.loop import LoopConfig, TpcLoop
from tpc_hw.control.sources import CallbackCorrection, ScriptedCorrection, source_device
from tpc_hw.errors import ConfigError
from tpc_hw.policy.dataset import Source, register_technique
from tpc_hw.policy.errors import PolicyError

from .fakes import FakeArm, LinearModel, LinePolicy, PositionIk


class SkinLikeNamedCorrection(ScriptedCorrection):
    """A class name with "skin" in it that declares the touchpad technique."""


def _loop(sources: list, clock: SimClock | None = None) -> TpcLoop:
    clock = clock or SimClock()
    arm = FakeArm(clock)
    arm.open()
    model = LinearModel()
    return TpcLoop(arm, LinePolicy(np.zeros(3), np.ones(3) * 0.01, duration_s=0.5, sigma=1e-4),
                   model=model, ik=PositionIk(model), sources=sources, clock=clock,
                   config=LoopConfig(settle_s=0.1))


def test_the_loop_labels_rows_with_the_declared_technique_not_the_class_name() -> None:
    assert _loop([SkinLikeNamedCorrection([])]).technique == "touchpad_correction"
    declared = ScriptedCorrection([], technique="skin_correction")
    assert _loop([declared]).technique == "skin_correction"


def test_a_new_technique_is_registered_and_declared() -> None:
    with pytest.raises(PolicyError):
        Source(technique="wrench_correction")
    register_technique("wrench_correction", correction=True)
    assert Source(technique="wrench_correction").is_correction
    src = CallbackCorrection(lambda t, q, pose: None, technique="wrench_correction")
    assert _loop([src]).technique == "wrench_correction"


def test_the_clock_check_finds_the_declared_device() -> None:
    """A source whose device runs on another simulated clock is refused, whatever the
    attribute holding the device is called."""

    class Dev:
        name = "ft_sensor"
        clock = SimClock()

    src = CallbackCorrection(lambda t, q, pose: None, device=Dev())
    assert source_device(src).name == "ft_sensor"
    with pytest.raises(ConfigError, match="ft_sensor"):
        _loop([src])
