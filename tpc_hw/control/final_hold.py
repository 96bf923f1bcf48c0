"""What the hand did while the loop held the final pose, carried into the recorded approach.

With ``settle_s > 0`` the TPC loop keeps the arm on the final target after the last tau: the
arm settles onto it (the velocity IK lags the target) and the teacher may still correct where the
motion ends. Every cycle of that hold writes the last row of the execution (the time index does
not advance, as in a pause while the teacher touches, 002 footnote 2), so the recorded trajectory
ends with a step between its last two rows. GMR cannot follow a step in one sample: a policy
refined (or reused) with such an execution ends between the pose before the step and the pose
after it, off where the hand actually ended (measured on the lab's tray reuse: an execution
ending 1 deg off the grasp gave a policy ending 19 deg off).

:func:`blend_final_hold` spreads the step over the final ``window_s`` of the approach with a
minimum-jerk ramp (0 at ``T - window_s``, 1 at ``T``): position and the accumulated correction
delta additively, orientation by the same fraction of the step's rotation (left-multiplied, as a
correction in the root frame). The last row keeps the measured end pose. The rows before the
window are the recorded ones. A correction the teacher makes at the end of a motion is a
correction of how it ends, which is what the blended approach tells the policy.

The hold also shows what the arm could not do: after it the arm has settled, so a target still
off the measured hand is a correction the arm did not carry out (held at a joint limit while the
teacher kept swiping; measured in the lab's bimanual reuse: the hand ended 7 deg off the goal,
the target 47 deg). :func:`realised_end_delta` records the last tau's accumulated correction as
far as the arm carried it out, so a reuse (002 Sec 2.4.2, which shifts D by delta) moves the
policy's end where the hand ended, not where the target had run to.

Runs once per execution, after the cycle (numpy + scipy; no real-time constraint).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def min_jerk(u: np.ndarray) -> np.ndarray:
    """The minimum-jerk ramp 10 u^3 - 15 u^4 + 6 u^5 on u clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def blend_final_hold(
    taus: np.ndarray,
    poses: np.ndarray,
    end_pose: np.ndarray,
    window_s: float,
    deltas: np.ndarray | None = None,
    end_delta: np.ndarray | None = None,
) -> None:
    """Spread the final-hold step into the approach, in place.

    ``taus`` (T,) s; ``poses`` (T, 7) [m, wxyz] whose last row is the pose at the end of the
    hold; ``end_pose`` (7,) the last row as it was when the motion reached its last tau (before
    the hold); ``deltas``/``end_delta`` the same for the accumulated correction (optional).
    ``window_s`` > 0: the length of the blended approach (s). Rows with NaN (not recorded) are
    left alone.
    """
    if window_s <= 0.0 or len(taus) < 2:
        return
    if not (np.all(np.isfinite(end_pose)) and np.all(np.isfinite(poses[-1]))):
        return
    T = float(taus[-1])
    idx = np.flatnonzero((taus > T - window_s) & (np.arange(len(taus)) < len(taus) - 1))
    idx = idx[np.all(np.isfinite(poses[idx]), axis=1)]
    if len(idx) == 0:
        return
    r = min_jerk((taus[idx] - (T - window_s)) / window_s)
    poses[idx, :3] += r[:, None] * (poses[-1, :3] - end_pose[:3])
    if deltas is not None and end_delta is not None:
        deltas[idx] += r[:, None] * (deltas[-1] - end_delta)
    step = Rotation.from_quat(poses[-1, 3:], scalar_first=True) * Rotation.from_quat(
        end_pose[3:], scalar_first=True
    ).inv()
    turn = Rotation.from_rotvec(r[:, None] * step.as_rotvec()[None, :])
    q = (turn * Rotation.from_quat(poses[idx, 3:], scalar_first=True)).as_quat(scalar_first=True)
    q[np.sum(q * poses[idx, 3:], axis=1) < 0] *= -1.0  # keep each row's hemisphere
    poses[idx, 3:] = q


def realised_end_delta(delta: np.ndarray, target: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The accumulated correction ``delta`` (7,) as the arm carried it out by the end of the
    hold: ``delta - (target - pose)``, i.e. the measured ``pose`` (7,; put in the ``target``'s
    quaternion hemisphere) less the target without the correction (all root frame). What the
    arm left undone is taken off whole: in the lab's bimanual reuse the undone part was not along
    the correction (additive quaternion increments on a turning frame), and a projection on
    delta left the reused policy where the target had run to. After the hold the policy's own
    residual is what remains of the arm's settling (~20 um in the loop tests)."""
    pose = np.array(pose, dtype=float)
    if float(pose[3:] @ target[3:]) < 0.0:
        pose[3:] = -pose[3:]
    return np.asarray(delta, dtype=float) - (np.asarray(target, dtype=float) - pose)
