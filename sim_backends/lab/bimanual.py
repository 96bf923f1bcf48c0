"""(d) The bimanual ball-into-basket task and its reuse for a cylinder (002 Sec 3.5, Figs 3.7-3.8).

The right hand carries the basket; its policy is in the root frame. The left hand carries the
object; its policy is expressed in the frame of the right hand (the basket), so the object is
placed relative to wherever the basket goes. The teacher demonstrates each arm separately
(teleoperating both at once degrades demonstrations, 002 footnote 4), demonstration i of the
left arm being paired with demonstration i of the right one. At run time the left policy's
prediction is brought to the root frame with the right hand's executed pose
(:class:`RelativePolicy`). Reuse for the cylinder: the left arm executes the ball policy while
the teacher guides it by touch to the cylinder pose above the basket; the accumulated
correction, resolved in the right-hand frame, shifts the relative dataset (tpc.reuse).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tpc_hw.policy import metrics, tpc
from tpc_hw.policy.dataset import Dataset, Source, mean_quaternion
from tpc_hw.policy.frames import (
    dataset_relative_to,
    pose_from_frame,
    pose_in_frame,
    pose_jacobian_from_frame,
    prediction_to_root,
)
from tpc_hw.sim_backends.lab import report as rp
from tpc_hw.sim_backends.lab.experiments import K_RANGE, Progress, Record, Scale, validated
from tpc_hw.sim_backends.lab.session import Lab
from tpc_hw.sim_backends.lab.stats import summarize
from tpc_hw.sim_backends.lab.teacher import SimTeacher, pose_error6
from tpc_hw.sim_backends.lab.world import BASKET, DROP_BALL, DROP_CYLINDER, RelativeTask


class RelativePolicy:
    """A left-hand policy in the right-hand frame, seen in the root frame along a right-hand
    trajectory ``right`` ((T, 8) rows [tau, pose], interpolated in tau)."""

    def __init__(self, policy: Any, right: np.ndarray) -> None:
        self.policy = policy
        self.right = np.asarray(right, dtype=float)
        self.duration_s = float(policy.duration_s)

    def right_pose(self, tau: float) -> np.ndarray:
        return _interp_pose(self.right, tau)

    def predict(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        mu, sigma = self.policy.predict(tau)
        mu, sigma = prediction_to_root(mu, sigma, self.right_pose(tau))
        if mu[3] < 0:  # the hemisphere of the arm's forward kinematics (qw >= 0)
            flip = np.r_[np.ones(3), -np.ones(4)]
            mu, sigma = mu * flip, sigma * np.outer(flip, flip)
        return mu, sigma

    def predict_batch(self, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = [self.predict(float(t)) for t in taus]
        return np.array([m for m, _ in out]), np.array([s for _, s in out])


def _success_rel(task: RelativeTask, policy: Any) -> float:
    S = metrics.test_set_S(policy)
    return float(np.mean([task.success(p) for p in S]))


def _relative_execution(res: Any, right: np.ndarray, hemisphere: np.ndarray) -> tpc.Execution:
    """An execution of the left arm (root frame) re-expressed in the right-hand frame."""
    frames = np.array([_interp_pose(right, t) for t in res.taus])
    poses = pose_in_frame(res.poses, frames)
    deltas = np.array(
        [pose_jacobian_from_frame(f).T @ d for f, d in zip(frames, res.deltas, strict=True)]
    )
    # the relative dataset keeps its quaternions in one hemisphere: bring poses and quaternion
    # increments into it (q and -q are the same rotation; their increments flip with them)
    flip = np.where(poses[:, 3:] @ hemisphere < 0, -1.0, 1.0)
    poses[:, 3:] *= flip[:, None]
    deltas[:, 3:] *= flip[:, None]
    return tpc.Execution(
        taus=res.taus,
        poses=poses,
        deltas=deltas,
        corrected=res.corrected,
        followed_mean=res.followed_mean,
    )


def _hemisphere(data: Dataset) -> np.ndarray:
    return mean_quaternion(data.points[:, 4:])


def _interp_pose(traj: np.ndarray, tau: float) -> np.ndarray:
    p = np.array([np.interp(tau, traj[:, 0], traj[:, c]) for c in range(1, 8)])
    p[3:] /= np.linalg.norm(p[3:])
    return p


def _left_execution(
    lab: Lab, teacher: SimTeacher, p_right: Any, p_left: Any, mode: str
) -> tuple[Any, np.ndarray, np.ndarray]:
    """The right arm carries the basket to its place, then the left arm runs ``p_left`` (in the
    right hand's frame) while the teacher guides it to the cylinder drop pose.

    Returns the left arm's loop result, the right hand's trajectory (T, 8) and the aim (7,).
    """
    right_exec = lab.execute(p_right, BASKET)
    right_traj = np.column_stack([right_exec.taus, right_exec.poses])
    aim = pose_from_frame(DROP_CYLINDER.goal, right_exec.poses[-1])
    res = lab.execute(
        RelativePolicy(p_left, right_traj),
        DROP_CYLINDER.root_task(),
        teacher=teacher,
        aim=aim,
        mode=mode,
    )
    return res, right_traj, aim


def bimanual_basket(lab: Lab, scale: Scale, progress: Progress) -> Record:
    rec = Record()
    for seed in scale.seeds:
        teacher = scale.teacher(seed)
        ball_root = DROP_BALL.root_task()
        progress(f"(d) seed {seed}: 4 demonstrations per arm (basket right, ball left)")
        right_demos = [lab.demonstrate(teacher, BASKET, i) for i in range(4)]
        left_demos = [
            lab.demonstrate(teacher, ball_root, i, aim=pose_from_frame(DROP_BALL.goal, r[-1, 1:]))
            for i, r in enumerate(right_demos)
        ]
        d_right = Dataset.from_demonstrations(
            right_demos, source=Source(f"teacher{seed}", "teleoperation", "basket")
        )
        d_left = Dataset.from_demonstrations(
            left_demos, source=Source(f"teacher{seed}", "teleoperation", "drop_ball"), arm="left"
        )
        d_rel = dataset_relative_to(d_left, d_right)
        p_right = tpc.derive(d_right, K_RANGE, seed=seed, covariance=scale.covariance)
        p_ball = tpc.derive(d_rel, K_RANGE, seed=seed, covariance=scale.covariance)

        progress(f"(d) seed {seed}: reuse of ball-into-basket for the cylinder")
        res, right_traj, cyl_aim = _left_execution(lab, teacher, p_right, p_ball, "reuse")
        err = pose_error6(cyl_aim, res.poses[-1])
        progress(
            f"(d) seed {seed}: corrected execution ended {100 * np.linalg.norm(err[:3]):.1f} cm"
            f" / {np.rad2deg(np.linalg.norm(err[3:])):.0f} deg from the cylinder drop pose"
            f" after {res.swipes} swipes"
        )
        p_cyl, d_cyl = tpc.reuse(
            p_ball,
            d_rel,
            _relative_execution(res, right_traj, _hemisphere(d_rel)),
            K_RANGE,
            seed=seed,
            task="drop_cylinder",
        )
        progress(f"(d) seed {seed}: refinement of the reused cylinder policy")
        p_cyl_r, d_cyl_r = p_cyl, d_cyl
        corrected_runs = 0
        for _ in range(scale.refine_executions):
            res, right_traj, _ = _left_execution(lab, teacher, p_right, p_cyl_r, "refine")
            ex_rel = _relative_execution(res, right_traj, _hemisphere(d_cyl_r))
            if not ex_rel.corrected.any():  # no correction: the teacher was satisfied
                rec.log.uncorrected += 1
            elif not res.corrector.satisfied(res.poses[-1]):
                rec.log.discarded += 1  # the teacher does not teach with a failed execution
            else:
                p_new, d_new = tpc.refine(p_cyl_r, d_cyl_r, ex_rel, k_range=K_RANGE, seed=seed)
                if validated(DROP_CYLINDER, p_cyl_r, p_new):
                    corrected_runs += 1
                    rec.log.refined += 1
                    p_cyl_r, d_cyl_r = p_new, d_new
                else:
                    rec.log.rejected += 1
        rec.rows.setdefault("corrected executions in refinement", []).append(corrected_runs)

        rows = {
            "basket (right, root frame)": BASKET.success_rate(metrics.test_set_S(p_right)),
            "ball into basket (left, in right-hand frame)": _success_rel(DROP_BALL, p_ball),
            "ball policy attempting the cylinder": _success_rel(DROP_CYLINDER, p_ball),
            "cylinder, reused": _success_rel(DROP_CYLINDER, p_cyl),
            "cylinder, reused + refined": _success_rel(DROP_CYLINDER, p_cyl_r),
        }
        for k, v in rows.items():
            rec.rows.setdefault(k, []).append(v)
        if seed == scale.seeds[0]:
            rec.policies.update(
                {
                    "bimanual_right_basket": p_right,
                    "bimanual_left_ball": p_ball,
                    "bimanual_left_cylinder_reused": p_cyl,
                    "bimanual_left_cylinder_refined": p_cyl_r,
                }
            )
            rec.datasets.update({"bimanual_right": d_right, "bimanual_left_relative": d_rel})
            rec.extra = {"ball": p_ball, "cyl": p_cyl, "cyl_r": p_cyl_r}
    return rec


def covariance_change_plot(path: Any, rec: Record) -> None:
    """Figs 3.7-3.8: normalised covariance over time of the left-hand policy before/after reuse
    and after refinement, position and orientation blocks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pols = rec.extra
    taus = np.linspace(0, pols["ball"].duration_s, 100)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for label, key in (
        ("ball (demonstrated)", "ball"),
        ("cylinder (reused)", "cyl"),
        ("cylinder (reused + refined)", "cyl_r"),
    ):
        _, sig = pols[key].predict_batch(np.clip(taus, 0, pols[key].duration_s))
        nc = metrics.normalised_covariance(sig)
        axes[0].plot(taus, nc["position"], label=label)
        axes[1].plot(taus, nc["orientation"], label=label)
    axes[0].set_title("left hand, position |S_x|^(1/6)")
    axes[1].set_title("left hand, orientation |S_q|^(1/8)")
    for ax in axes:
        ax.set_xlabel("tau (s)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def bimanual_tables(rec: Record) -> list[rp.Table]:
    t = rp.Table(
        "bimanual_basket",
        "(d) Bimanual ball-into-basket and its reuse for a cylinder: success on S (%), "
        "mean ± sd [95 % CI] over seeds",
        ["policy", "success on S (%)", "paper"],
    )
    paper = {
        "ball policy attempting the cylinder": "not reported",
        "cylinder, reused": "placed (Fig 3.6)",
        "cylinder, reused + refined": "placed, envelope narrowed (Fig 3.8)",
    }
    for k, runs in rec.rows.items():
        if k == "corrected executions in refinement":
            continue
        t.add(k, summarize(runs).cell(100.0), paper.get(k, "task achieved (Fig 3.6)"))
    return [t]
