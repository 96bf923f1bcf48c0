"""Item 4 end to end: the sim teacher corrects by skin, the classifier and M move the target.

A minimal closed loop at 100 Hz (IK velocity step on the kinematic model, no policy): the
:class:`SkinTouchCorrector` watches the hand, touches the sim skin with the class that moves it
toward its aim, :class:`SkinCorrectionSource` classifies the touch (10 Hz, ``ell`` frames
late) and returns increments that shift the target; the hand ends nearer the aim.
"""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.control.mapping import skin_class_increment
from tpc_hw.robot.ik import IkController
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.sim_backends.skin import SimSkin, SimSkinConfig
from tpc_hw.sim_backends.skin_teacher import SkinTeacher, SkinTouchCorrector
from tpc_hw.tactile.bias import BiasParams
from tpc_hw.tactile.classifier import train
from tpc_hw.tactile.features import FeatureParams
from tpc_hw.tactile.som import SomParams
from tpc_hw.tactile.source import SkinCorrectionSource

Q0 = np.array([-0.5, 0.4, 0.2, 0.9, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("cls", [2, 5])
def test_teacher_corrects_the_hand_toward_its_aim_through_the_skin(sim_session, cls):
    eps = sim_session[2].usable()
    clf = train([e.clean_raw() for e in eps], [e.labels() for e in eps],
                FeatureParams(5, 0.0, 1.0), SomParams(12, 12), BiasParams(ell=2))
    model = ArmModel("right")
    ik = IkController(model)
    clock = SimClock()
    skin = SimSkin(SimSkinConfig(rate_hz=10.0), clock=clock, seed=11).open()
    q = Q0.copy()
    target = model.fk(q)
    offset = skin_class_increment(cls, model.forearm_rotation(q), 0.03, 0.0)[:3]
    aim = target.copy()
    aim[:3] += offset  # 3 cm in the direction of class `cls`
    duration = 12.0
    corrector = SkinTouchCorrector(SkinTeacher(skin, seed=3), aim, model, duration,
                                   checks=tuple(np.linspace(0.05, 0.8, 8)), step_m=0.002,
                                   accept_m=0.006)
    source = SkinCorrectionSource(skin, clf, model, step_m=0.002, step_rad=0.01)
    err0 = np.linalg.norm(model.fk(q)[:3] - aim[:3])
    dt = 0.01
    for _ in range(round(duration / dt)):
        clock.advance_s(dt)
        corrector.step(clock.now_ns(), q)
        d = source.correction(clock.now_ns(), q, target)
        if d is not None:
            target = target + d
            target[3:] /= np.linalg.norm(target[3:])
        q = q + ik.velocity(q, target, dt) * dt
    err1 = np.linalg.norm(model.fk(q)[:3] - aim[:3])
    assert corrector.corrections and corrector.corrections[0] == cls
    assert err1 < 0.5 * err0, (err0, err1, corrector.corrections)
