"""Issue 8 item 4 in the real TPC loop: the sim teacher corrects an execution by skin.

On the default sim rig (sim lab): 3 teleoperated demonstrations -> policy; the rig's own skin is
calibrated by a scripted labelling session; then one execution with the SkinCorrectionSource,
the sim teacher touching the skin toward an aim 3 cm above (class "up") where the policy ends.
The corrected execution ends nearer the aim than the plain one, its corrected rows are labelled
``skin_correction`` and the refined policy is returned.
"""

from __future__ import annotations

import numpy as np

from tpc_hw.calibration.label_tool import run_scripted
from tpc_hw.calibration.skin_model import training_data
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.mapping import skin_class_increment
from tpc_hw.control.settings import LoopConfig
from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset
from tpc_hw.sim_backends.lab.session import Q_HOME, Lab
from tpc_hw.sim_backends.lab.teacher import SimTeacher
from tpc_hw.sim_backends.lab.world import TASKS
from tpc_hw.sim_backends.skin_teacher import (
    SkinTeacher,
    SkinTeacherInTheLoop,
    SkinTouchCorrector,
)
from tpc_hw.tactile.classifier import train
from tpc_hw.tactile.dataset import load_recording
from tpc_hw.tactile.features import FeatureParams
from tpc_hw.tactile.source import SkinCorrectionSource


def test_skin_corrections_refine_an_execution(tmp_path):
    lab = Lab.open()
    try:
        task, teacher = TASKS["ball"], SimTeacher()
        demos = [lab.demonstrate(teacher, task, i) for i in range(3)]
        ds = Dataset.from_demonstrations(demos, n_points=100, source="teleoperation")
        policy = tpc.derive(ds, k_range=range(2, 5))
        skin = lab.session.require("skin")
        run_scripted(str(tmp_path / "s.jsonl"), examples=10, seed=1, skin=skin)
        raws, labels, _ = training_data(load_recording(tmp_path / "s.jsonl"))
        clf = train(raws, labels, FeatureParams(5, 0.0, 1.0))
        model = lab.models["right"]
        aim = np.array(policy.predict(policy.duration_s)[0], dtype=float)
        aim[:3] += skin_class_increment(2, model.forearm_rotation(Q_HOME), 0.03, 0.0)[:3]

        def execute(with_teacher: bool):
            lab.move_to("right", Q_HOME)
            source = SkinCorrectionSource(skin, clf, model, step_m=0.003, step_rad=0.02)
            corrector = SkinTouchCorrector(
                SkinTeacher(skin, seed=5), aim, model, float(policy.duration_s),
                checks=(0.2, 0.35, 0.5, 0.65, 0.8, 0.95), step_m=0.003, step_rad=0.02,
                accept_m=0.006, accept_rad=0.3, policy=policy)
            sources = [SkinTeacherInTheLoop(corrector, source)] if with_teacher else []
            loop = TpcLoop(lab.arm("right"), policy, model=model, ik=lab.iks["right"],
                           sources=sources, clock=lab.clock, config=LoopConfig(mode="refine"))
            res = loop.run(ds, adapt=True)
            lab.arm("right").deactivate()
            assert res.completed, res.aborted
            err = float(np.linalg.norm(res.execution.poses[-1][:3] - aim[:3]))
            return res, err, corrector

        plain, err_plain, _ = execute(False)
        corrected, err_skin, corrector = execute(True)
        assert not plain.execution.corrected.any()
        assert corrector.corrections and corrector.corrections[0] == 2  # "up" first
        assert corrected.execution.corrected.any()
        assert corrected.technique == "skin_correction"
        assert err_skin < 0.6 * err_plain, (err_plain, err_skin, corrector.corrections)
        assert corrected.policy is not None
    finally:
        lab.close()
