"""(e) Refinement by skin (seed 003 in the TPC loop): the teacher corrects through ROBOSKIN.

The rig's simulated forearm skin is first calibrated as a lab would: a scripted labelling
session (:func:`tpc_hw.calibration.label_tool.run_scripted`, the sim teacher touching each of the
8 movement classes), then the classifier of 003 (with the touch's motion features, from the
skin's layout) is trained on it and cross-validated by whole touch (the report's accuracy lines,
with 003's frame folds beside, and ``plots/skin_confusion.png``). The ball policy from 4
teleoperated demonstrations is then executed while the teacher touches the skin the way that
moves the hand toward the grasp; the classifier's label, executed ``l`` steps late, becomes a
correction through :func:`tpc_hw.control.mapping.skin_class_increment`, and a corrected
execution refines the policy under the touchpads' rules (:func:`.experiments.refine_n`): an
execution the teacher is not content with (:meth:`SkinTouchCorrector.satisfied`) is not taught
with, and a refined policy is kept only if :func:`.experiments.validated`. Without them one
execution that a misread touch sent off the grasp refined the ball's policy from 90 % to 10 %
on S (seed 0 of the full demo), and which seed that happened to moved with the last bits of EM.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from tpc_hw.calibration.label_tool import run_scripted
from tpc_hw.calibration.skin_model import training_data
from tpc_hw.control.loop import TpcLoop
from tpc_hw.control.settings import LoopConfig
from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset, Source
from tpc_hw.sim_backends.lab import report as rp
from tpc_hw.sim_backends.lab.experiments import (
    K_RANGE,
    Progress,
    Record,
    Scale,
    keep_refined,
    success_breakdown,
)
from tpc_hw.sim_backends.lab.session import LAB_LOOP_RATE_HZ, Q_HOME, Lab
from tpc_hw.sim_backends.lab.teacher import ACCEPT_FRACTION, SimTeacher, pose_error6
from tpc_hw.sim_backends.lab.world import TASKS
from tpc_hw.sim_backends.skin_teacher import SkinTeacher, SkinTeacherInTheLoop, SkinTouchCorrector
from tpc_hw.tactile.classifier import CLASS_NAMES, train
from tpc_hw.tactile.dataset import load_recording
from tpc_hw.tactile.evaluation import TouchEvaluation, evaluate_by_touch, plot_confusion
from tpc_hw.tactile.features import FeatureParams
from tpc_hw.tactile.source import SkinCorrectionSource

STEP_M = 0.003
STEP_RAD = 0.02
ACCEPT_M, ACCEPT_RAD = 0.006, 0.3
"""The skin teacher's own acceptance of where the hand is heading (m, rad); like the touchpads'
teacher (:data:`~.teacher.ACCEPT_FRACTION`) it also leaves alone a hand within 40 % of the
grasp's tolerances."""


def skin_refinement(lab: Lab, scale: Scale, progress: Progress) -> Record:
    rec = Record()
    skin = lab.session.require("skin")
    progress("(e) calibrating the skin classifier: scripted labelling session, 8 classes")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "touches.jsonl"
        run_scripted(str(path), examples=10, seed=1, skin=skin)
        session = load_recording(path)
        raws, labels, _ = training_data(session)
    features = FeatureParams(5, 0.0, 1.0)
    progress("(e) cross-validating the skin classifier by whole touch (and over frames)")
    rec.extra["classifier"] = evaluate_by_touch(raws, labels, features, layout=session.layout)
    clf = train(raws, labels, features, layout=session.layout)
    for seed in scale.seeds:
        # every seed on a lab of its own, as (a)-(d) have (:func:`.demo.run_unit`): a seed's
        # devices then start as every other seed's did, whatever the seeds before it did
        seed_lab = Lab.open(lab.session.rig)
        seed_lab.on_loop = lab.on_loop
        try:
            _refine_by_skin(seed_lab, scale, progress, clf, seed, rec)
        finally:
            seed_lab.close()
    return rec


def _refine_by_skin(lab: Lab, scale: Scale, progress: Progress, clf: Any, seed: int,
                    rec: Record) -> None:
    """One seed of (e) on ``lab``: 4 demonstrations of the ball, then ``refine_executions``
    executions corrected through the skin (``clf`` classifies the touches); rows into ``rec``."""
    skin = lab.session.require("skin")
    model = lab.models["right"]
    task = TASKS["ball"]
    teacher = SimTeacher(seed)
    progress(f"(e) seed {seed}: ball, 4 demonstrations + refinement by skin")
    demos = [lab.demonstrate(teacher, task, i) for i in range(4)]
    data = Dataset.from_demonstrations(
        demos, source=Source(f"teacher{seed}", "teleoperation", "ball")
    )
    policy = p4 = tpc.derive(data, K_RANGE, seed=seed)
    n_touches = 0
    for k in range(scale.refine_executions):
        lab.move_to("right", Q_HOME)
        source = SkinCorrectionSource(skin, clf, model, step_m=STEP_M, step_rad=STEP_RAD)
        corrector = SkinTouchCorrector(
            SkinTeacher(skin, seed=100 * seed + k),
            task.goal,
            model,
            float(policy.duration_s),
            checks=(0.5, 0.6, 0.7, 0.8, 0.9, 0.95),
            step_m=STEP_M,
            step_rad=STEP_RAD,
            accept_m=max(ACCEPT_M, ACCEPT_FRACTION * min(task.region.tol_xyz)),
            accept_rad=max(ACCEPT_RAD, ACCEPT_FRACTION * task.region.tol_angle_rad),
            policy=policy,
        )
        loop = TpcLoop(
            lab.arm("right"),
            policy,
            model=model,
            ik=lab.iks["right"],
            sources=[SkinTeacherInTheLoop(corrector, source)],
            clock=lab.clock,
            config=LoopConfig(mode="refine", settle_s=1.0, rate_hz=LAB_LOOP_RATE_HZ),
        )
        lab.observe(loop, task.name)
        res = loop.run(data, adapt=True)
        lab.arm("right").deactivate()
        n_touches += len(corrector.corrections)
        end = res.execution.poses[-1]
        content = res.policy is not None and corrector.satisfied(end)
        if keep_refined(rec.log, task, policy, res.policy, content):
            policy, data = res.policy, res.dataset
        err = pose_error6(task.goal, end)
        rec.rows.setdefault("end error cm", []).append(100 * float(np.linalg.norm(err[:3])))
    rec.rows.setdefault("4d", []).append(success_breakdown(task, p4)["full"])
    rec.rows.setdefault("4d + skin refinement", []).append(
        success_breakdown(task, policy)["full"]
    )
    rec.rows.setdefault("touches", []).append(n_touches)
    if seed == scale.seeds[0]:
        rec.policies["ball_4d_skin_refined"] = policy


def skin_plots(folder: Path, rec: Record) -> list[Path]:
    """``skin_confusion.png``: the classifier's confusion matrix, folds by whole touch."""
    ev: TouchEvaluation | None = rec.extra.get("classifier")
    if ev is None:
        return []
    title = (f"(e) skin classifier, {ev.n_folds} folds by whole touch: balanced "
             f"{100 * ev.touch_balanced:.1f} % (frame folds {100 * ev.frame_balanced:.1f} %)")
    return [plot_confusion(ev.confusion, CLASS_NAMES, folder / "skin_confusion.png", title)]


def classifier_table(ev: TouchEvaluation) -> rp.Table:
    t = rp.Table(
        "skin_classifier",
        "(e) Skin classifier on the scripted labelling session: folds by whole touch "
        "(headline) and 003's frame folds",
        ["folds", "accuracy (%)", "balanced accuracy (%)", "slide classes (%)"],
    )
    t.add(f"by whole touch ({ev.n_folds}-fold, {ev.n_touches} touches)",
          rp.pct((ev.touch_acc, float(ev.touch_fold_acc.std()))), rp.pct(ev.touch_balanced),
          rp.pct(ev.slide_balanced))
    t.add(f"frames (003, {ev.n_folds}-fold)",
          rp.pct((ev.frame_acc, float(ev.frame_fold_acc.std()))), rp.pct(ev.frame_balanced), "")
    return t


def skin_tables(rec: Record) -> list[rp.Table]:
    t = rp.Table(
        "skin_refinement",
        "(e) Ball: refinement by skin (classifier of 003), success on S (%)",
        ["policy", "success on S (%)", "skin touches", "corrected executions end (cm from grasp)"],
    )
    touches = np.mean(rec.rows["touches"])
    end = np.asarray(rec.rows["end error cm"])
    for key in ("4d", "4d + skin refinement"):
        a = np.asarray(rec.rows[key])
        t.add(
            key,
            rp.pct((float(a.mean()), float(a.std()))),
            f"{touches:.0f}" if key != "4d" else "",
            f"{end.mean():.1f} ± {end.std():.1f}" if key != "4d" else "",
        )
    ev = rec.extra.get("classifier")
    return [t] if ev is None else [classifier_table(ev), t]
