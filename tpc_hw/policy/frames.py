"""Frames of a policy: the robot root, an object's frame, or the other hand's frame (002 Sec 3.5).

A pose is 7-D [x, y, z (m), qw, qx, qy, qz]. Expressing a pose in a frame F with pose
(t_F, q_F) in the root frame ``root_link`` is  p' = R_F^T (p - t_F),  q' = conj(q_F) * q.
Both maps are linear in (p, q) for a fixed frame: the position map is a rotation plus a shift,
the quaternion map a left multiplication, whose 4x4 matrix is orthogonal. So a whole GMM (means
and covariances) is re-expressed exactly by z' = A z + b, Sigma' = A Sigma A^T, and because A is
orthogonal on each block the isotropic EM regulariser is unchanged: fitting re-expressed data
gives the re-expressed fit.

Bimanual tasks (002 Sec 3.5): the right hand is expressed in the root frame, the left hand in a
frame centred on the right end effector; that frame moves, so the left-hand data are
re-expressed row by row (:func:`dataset_relative_to`) and a prediction is brought back to the
root frame at run time with the current right-hand pose (:func:`prediction_to_root`).

Quaternion algebra is written out here (a few lines) because the loop needs it per step on
small arrays; scipy's Rotation is used for rotation matrices.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from tpc_hw.policy.dataset import Dataset, align_hemisphere, mean_quaternion
from tpc_hw.policy.errors import PolicyError
from tpc_hw.policy.gmm import GMM

if TYPE_CHECKING:  # tpc imports this module
    from tpc_hw.policy.tpc import Policy


def quat_left_matrix(q: np.ndarray) -> np.ndarray:
    """4x4 matrix L(q) with q * p = L(q) p (Hamilton product, wxyz)."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def quat_right_matrix(q: np.ndarray) -> np.ndarray:
    """4x4 matrix R(q) with p * q = R(q) p (Hamilton product, wxyz)."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions (..., 4) wxyz (broadcasting)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse for unit quaternions) of q (..., 4) wxyz."""
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3,3) (or (N,3,3)) of unit quaternion(s) wxyz."""
    return Rotation.from_quat(np.asarray(q, dtype=float), scalar_first=True).as_matrix()


def _check_pose(pose: np.ndarray, name: str) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1] != 7 or not np.all(np.isfinite(pose)):
        raise PolicyError(f"{name} must be finite (..., 7) poses [x, y, z, qw, qx, qy, qz]")
    if np.any(np.abs(np.linalg.norm(pose[..., 3:], axis=-1) - 1.0) > 1e-6):
        raise PolicyError(f"{name}: quaternions must have unit norm")
    return pose


def pose_in_frame(poses: np.ndarray, frame_pose: np.ndarray) -> np.ndarray:
    """Root-frame poses (N,7) expressed in frame F given as (7,) or per row (N,7) in root."""
    poses = _check_pose(poses, "poses")
    f = _check_pose(frame_pose, "frame_pose")
    R = rotation_matrix(f[..., 3:])
    p = np.einsum("...ji,...j->...i", R, poses[..., :3] - f[..., :3])
    q = quat_mul(quat_conj(f[..., 3:]), poses[..., 3:])
    return np.concatenate([np.broadcast_to(p, q.shape[:-1] + (3,)), q], axis=-1)


def pose_from_frame(poses: np.ndarray, frame_pose: np.ndarray) -> np.ndarray:
    """Poses (N,7) given in frame F back to the root frame (inverse of :func:`pose_in_frame`)."""
    poses = _check_pose(poses, "poses")
    f = _check_pose(frame_pose, "frame_pose")
    R = rotation_matrix(f[..., 3:])
    p = np.einsum("...ij,...j->...i", R, poses[..., :3]) + f[..., :3]
    q = quat_mul(f[..., 3:], poses[..., 3:])
    return np.concatenate([np.broadcast_to(p, q.shape[:-1] + (3,)), q], axis=-1)


def pose_jacobian_from_frame(frame_pose: np.ndarray) -> np.ndarray:
    """7x7 matrix J = blockdiag(R_F, L(q_F)) mapping frame-F pose offsets to root-frame ones."""
    f = _check_pose(frame_pose, "frame_pose")
    J = np.zeros((7, 7))
    J[:3, :3] = rotation_matrix(f[3:])
    J[3:, 3:] = quat_left_matrix(f[3:])
    return J


def prediction_to_root(mu: np.ndarray, sigma: np.ndarray, frame_pose: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """A GMR prediction (mu (7,), Sigma (7,7)) made in frame F brought to the root frame."""
    J = pose_jacobian_from_frame(frame_pose)
    return pose_from_frame(mu, frame_pose), J @ sigma @ J.T


def _affine_for_frame(frame_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A (8,8), b (8,)) with row' = A row + b re-expressing [tau, pose] rows in frame F."""
    f = _check_pose(frame_pose, "frame_pose")
    R = rotation_matrix(f[3:])
    A = np.zeros((8, 8))
    A[0, 0] = 1.0
    A[1:4, 1:4] = R.T
    A[4:, 4:] = quat_left_matrix(quat_conj(f[3:]))
    b = np.zeros(8)
    b[1:4] = -R.T @ f[:3]
    return A, b


def transform_gmm(gmm: GMM, A: np.ndarray, b: np.ndarray) -> GMM:
    """The GMM of rows A z + b (exact for any linear map A (D,D) and shift b (D,))."""
    return GMM(gmm.priors.copy(), gmm.means @ A.T + b, A @ gmm.covariances @ A.T, reg=gmm.reg,
               log_likelihood=gmm.log_likelihood, n_samples=gmm.n_samples, n_iter=gmm.n_iter,
               converged=gmm.converged, bic_scores=dict(gmm.bic_scores))


def gmm_in_frame(gmm: GMM, frame_pose: np.ndarray) -> GMM:
    """A GMM over root-frame rows re-expressed in a fixed frame F (pose (7,) in root)."""
    A, b = _affine_for_frame(frame_pose)
    return transform_gmm(gmm, A, b)


def dataset_in_frame(dataset: Dataset, frame_pose: np.ndarray, frame: str) -> Dataset:
    """A root-frame dataset re-expressed in frame ``frame`` (e.g. "object:cylinder") whose pose
    in root is ``frame_pose``: (7,) for a fixed frame, or (N,7), one per row, for a moving one."""
    if dataset.frame != "root":
        raise PolicyError(f"dataset is in frame {dataset.frame!r}; re-express from 'root' only")
    pts = np.array(dataset.points)
    pts[:, 1:] = pose_in_frame(pts[:, 1:], frame_pose)
    pts[:, 4:] = align_hemisphere(pts[:, 4:], mean_quaternion(pts[:, 4:]))
    return dataclasses.replace(dataset, points=pts, frame=frame)


def dataset_relative_to(dataset: Dataset, reference: Dataset, frame: str = "hand:right"
                        ) -> Dataset:
    """Dataset ``dataset`` (e.g. left hand) expressed, row by row, in the frame of the
    ``reference`` end effector (e.g. right hand) at the same execution and time index."""
    if dataset.frame != "root" or reference.frame != "root":
        raise PolicyError("both datasets must be in the root frame")
    ref_rows = {(int(e), int(j)): i for i, (e, j) in
                enumerate(zip(reference.execution, reference.tau_index, strict=True))}
    try:
        idx = np.array([ref_rows[(int(e), int(j))] for e, j in
                        zip(dataset.execution, dataset.tau_index, strict=True)], dtype=int)
    except KeyError as exc:
        raise PolicyError(f"reference has no row for (execution, tau_index) {exc.args[0]}") from exc
    return dataset_in_frame(dataset, reference.points[idx, 1:], frame)


def policy_in_frame(policy: Policy, frame_pose: np.ndarray, frame: str) -> Policy:
    """A root-frame :class:`~tpc_hw.policy.tpc.Policy` re-expressed in a fixed frame ``frame``
    (e.g. "object:cylinder") whose pose in root is ``frame_pose`` (7,); exact (see module doc)."""
    if policy.frame != "root":
        raise PolicyError(f"policy is in frame {policy.frame!r}; re-express from 'root' only")
    return dataclasses.replace(policy, gmm=gmm_in_frame(policy.gmm, frame_pose), frame=frame)
