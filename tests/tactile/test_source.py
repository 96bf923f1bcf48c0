"""SkinCorrectionSource: the skin classifier as a TPC correction source (003 §3.3, mapping M)."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.control.mapping import skin_class_increment
from tpc_hw.control.sources import CorrectionSource
from tpc_hw.errors import StaleDataError
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.base import FaultConfig
from tpc_hw.sim_backends.skin import SimSkin, SimSkinConfig
from tpc_hw.sim_backends.skin_teacher import SkinTeacher
from tpc_hw.tactile.bias import BiasParams
from tpc_hw.tactile.classifier import train
from tpc_hw.tactile.features import FeatureParams
from tpc_hw.tactile.som import SomParams
from tpc_hw.tactile.source import SkinCorrectionSource

Q = np.array([-0.5, 0.4, 0.2, 0.9, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def clf(sim_session):
    eps = sim_session[2].usable()
    return train([e.clean_raw() for e in eps], [e.labels() for e in eps],
                 FeatureParams(5, 0.0, 1.0), SomParams(12, 12), BiasParams(ell=2))


@pytest.fixture(scope="module")
def model():
    return ArmModel("right")


def _run(source, clock, seconds, pose, rate_hz=100.0):
    out = []
    for _ in range(round(seconds * rate_hz)):
        clock.advance_s(1.0 / rate_hz)
        d = source.correction(clock.now_ns(), Q, pose)
        out.append(d)
        if d is not None:
            pose = pose + d
            pose[3:] /= np.linalg.norm(pose[3:])
    return out, pose


@pytest.mark.parametrize("cls", [2, 4, 5])
def test_a_class_touch_moves_the_target_along_that_class(clf, model, cls):
    clock = SimClock()
    # the skin the classifier was calibrated on (seed 11), running at the 10 Hz of 003
    skin = SimSkin(SimSkinConfig(rate_hz=10.0), clock=clock, seed=11).open()
    src = SkinCorrectionSource(skin, clf, model, step_m=0.002, step_rad=0.01)
    assert isinstance(src, CorrectionSource)
    pose0 = model.fk(Q)
    idle, pose = _run(src, clock, 1.0, pose0.copy())
    assert all(d is None for d in idle) and not src.touching
    SkinTeacher(skin, seed=cls).perform(cls)
    moved, pose = _run(src, clock, 3.0, pose)
    assert any(d is not None for d in moved)
    executed = [e for _, _, e in src.labels if e is not None and e != 8]
    assert executed and np.bincount(executed).argmax() == cls
    want = skin_class_increment(cls, model.forearm_rotation(Q), 1.0, 1.0)[:3]
    dp = pose[:3] - pose0[:3]
    assert dp @ want / np.linalg.norm(dp) > 0.8  # mostly along the class direction
    assert np.linalg.norm(dp) <= 0.002 * 31  # at most one step per skin frame
    after, _ = _run(src, clock, 2.0, pose)
    assert after[-1] is None and not src.touching  # released: corrections stop


def test_roll_changes_the_orientation_and_keeps_a_unit_quaternion(model):
    from tpc_hw.tactile.source import _quat_left_multiply

    q0 = model.fk(Q)[3:]
    w = skin_class_increment(6, model.forearm_rotation(Q), 0.002, 0.05)[3:]
    q1 = _quat_left_multiply(w, q0)
    assert abs(np.linalg.norm(q1) - 1.0) < 1e-12
    assert np.isclose(2 * np.arccos(min(1.0, abs(q1 @ q0))), 0.05, atol=1e-9)


def test_a_frozen_skin_is_reported_as_stale(clf, model):
    clock = SimClock()
    skin = SimSkin(SimSkinConfig(rate_hz=10.0, faults=FaultConfig(freeze_after_s=0.3)),
                   clock=clock, seed=1).open()
    src = SkinCorrectionSource(skin, clf, model, max_age_s=0.5)
    with pytest.raises(StaleDataError):
        _run(src, clock, 2.0, model.fk(Q))
