"""The TPC loop's per-arm arithmetic in two compiled calls over one packed lane buffer.

Per arm and cycle the loop ran five compiled kernels from Python (the kinematics pass, the
prediction, the IK step, the smoother's target clip, the safety limit), each unboxing its
arrays (numba's dispatch costs ~0.15 us per array argument warm, several times that on the
loop's cold caches) and each reached through one or two Python methods. The arithmetic between
the correction sources (Python objects polled in between) and ruckig (a C++ binding) now runs
in two calls:

- :func:`front_kernel`: the kinematics pass at the measured joints and the measured pose
  (:func:`~tpc_hw.robot.kinematics_kernel.chain_pass_pose`), then the prediction on the tau
  grid (:func:`~tpc_hw.control.predict_kernel.predict_kernel`: GMR mean, the reference hand's
  frame, delta_lambda, the accumulated correction), writing ``target``;
- :func:`ik_clip_kernel`: the IK step toward ``target``
  (:func:`~tpc_hw.robot.kernels.ik_step_kernel`) and, when it succeeds (finite ``dq``), the
  smoother's velocity target clipped to the scaled limits
  (:func:`~tpc_hw.control.smoothing.clip_velocity_kernel`).

Both call the very same compiled functions in the same order as the separate calls (IEEE
double, no fast-math), so the numbers are bit for bit the separate path's
(``tests/control/test_cycle_kernel.py``).

The lane buffer (:func:`lane_buffer`, one float64 vector) holds the pass's outputs and the
prediction's scratch at the offsets below; the loop keeps numpy views of it (``p``, ``R``,
``J``, the pose, the target), so the rest of the cycle reads them as before. Units: positions
m, quaternions wxyz, root frame; ``R`` the hand rotation, ``R_w`` the wrist rotation, ``J`` the
(6, n) hand Jacobian (``LOCAL_WORLD_ALIGNED``).

Hand-written: numba fuses nothing by itself across Python calls; this module only composes the
existing kernels.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from tpc_hw.control.kernel_cache import check_fresh
from tpc_hw.control.predict_kernel import predict_kernel
from tpc_hw.control.smoothing import clip_velocity_kernel
from tpc_hw.robot.kernels import OK as IK_OK
from tpc_hw.robot.kernels import ik_step_kernel
from tpc_hw.robot.kinematics_kernel import chain_pass_pose

__all__ = ["B_J", "B_POSE", "B_P", "B_R", "B_RW", "B_TARGET", "B_WORK", "check_cycle_kernels",
           "front_kernel", "ik_clip_kernel", "lane_buffer", "lane_views", "warm"]

# offsets in the lane buffer: p (3), R (3x3), R_w (3x3), pose (7), target (7), the prediction's
# scratch (4x7), then J (6 x n)
B_P = 0
B_R = 3
B_RW = 12
B_POSE = 21
B_TARGET = 28
B_WORK = 35
B_J = 63


def lane_buffer(n_joints: int) -> np.ndarray:
    """A zeroed lane buffer for ``n_joints`` joints with ``R`` and ``R_w`` the identity."""
    buf = np.zeros(B_J + 6 * n_joints)
    buf[B_R:B_R + 9:4] = 1.0
    buf[B_RW:B_RW + 9:4] = 1.0
    return buf


def lane_views(buf: np.ndarray, n_joints: int) -> dict[str, np.ndarray]:
    """The C-contiguous views of a lane buffer by name (``p``, ``R``, ``R_w``, ``pose``,
    ``target``, ``work``, ``J``): what the kernels write, for the Python side to read."""
    return {
        "p": buf[B_P:B_P + 3],
        "R": buf[B_R:B_R + 9].reshape(3, 3),
        "R_w": buf[B_RW:B_RW + 9].reshape(3, 3),
        "pose": buf[B_POSE:B_POSE + 7],
        "target": buf[B_TARGET:B_TARGET + 7],
        "work": buf[B_WORK:B_WORK + 28].reshape(4, 7),
        "J": buf[B_J:B_J + 6 * n_joints].reshape(6, n_joints),
    }


@njit(cache=True, fastmath=False)
def front_kernel(chain: np.ndarray, q: np.ndarray, buf: np.ndarray, mus: np.ndarray,
                 sigma_invs: np.ndarray, j: int, use_dl: bool, delta: np.ndarray,
                 lambda_max: float, has_ref: bool, ref_buf: np.ndarray, hemi: np.ndarray
                 ) -> int:
    """The kinematics pass at ``q`` into ``buf`` and the prediction at tau-grid row ``j``.

    ``mus`` (T, 7) the GMR means of the grid, ``sigma_invs`` (T, 7, 7) their inverses (row
    ``j`` read only with ``use_dl``; any (1, 7, 7) array otherwise, with ``j`` 0 for it: see
    the caller). ``ref_buf``: the reference hand's lane buffer (its pose and ``R``, this
    cycle's) when ``has_ref``; ``hemi`` (4,) the root-frame mean's quaternion hemisphere of
    the previous cycle (updated; zeros before the first). Returns the prediction's status
    (:data:`tpc_hw.control.predict_kernel.OK` or ``NOT_FINITE``)."""
    n = q.shape[0]
    R = buf[B_R:B_R + 9].reshape((3, 3))
    pose = buf[B_POSE:B_POSE + 7]
    chain_pass_pose(chain, q, buf[B_P:B_P + 3], R, buf[B_J:B_J + 6 * n].reshape((6, n)),
                    buf[B_RW:B_RW + 9].reshape((3, 3)), pose)
    js = j if use_dl else 0
    return predict_kernel(pose, mus[j], sigma_invs[js], use_dl, delta, lambda_max, has_ref,
                          ref_buf[B_POSE:B_POSE + 7], ref_buf[B_R:B_R + 9].reshape((3, 3)), hemi,
                          buf[B_WORK:B_WORK + 28].reshape((4, 7)), buf[B_TARGET:B_TARGET + 7])


@njit(cache=True, fastmath=False)
def ik_clip_kernel(q: np.ndarray, buf: np.ndarray, dt: float, params: np.ndarray,
                   C: np.ndarray, dq: np.ndarray, e: np.ndarray, v_max: np.ndarray,
                   vt: np.ndarray) -> int:
    """The packed IK step toward the buffer's target (its ``p``, ``R``, ``J``), then, if it
    succeeded, ``vt`` = ``dq`` clipped to ``v_max`` (the smoother's velocity target).

    ``params``, ``C``: the IK controller's packed constants and coupled-limit matrix. Returns
    the IK step's status; ``vt`` is written only with :data:`tpc_hw.robot.kernels.OK` (then
    ``dq`` is finite)."""
    n = q.shape[0]
    st = ik_step_kernel(q, buf[B_P:B_P + 3], buf[B_R:B_R + 9].reshape((3, 3)),
                        buf[B_J:B_J + 6 * n].reshape((6, n)), buf[B_TARGET:B_TARGET + 7], dt,
                        params, C, dq, e)
    if st == IK_OK:
        clip_velocity_kernel(dq, v_max, vt)
    return st


_WARM: list[bool] = []


def _front_case() -> tuple[Any, ...]:
    """A fixed :func:`front_kernel` input on a 7-joint chain through every callee module (the
    relative branch with delta_lambda: ``gemm_nt``)."""
    from tpc_hw.robot.kinematics import ArmModel

    rng = np.random.default_rng(16)
    chain = np.ascontiguousarray(ArmModel("right").chain, dtype=float)
    a = rng.normal(size=(7, 7))
    mus = rng.normal(size=(3, 7))
    mus[:, 3:] /= np.linalg.norm(mus[:, 3:], axis=1, keepdims=True)
    ref = lane_buffer(7)
    ref[B_POSE:B_POSE + 7] = mus[0]
    ref[B_POSE + 3] = -abs(ref[B_POSE + 3])
    ref[B_R:B_R + 9] = np.linalg.qr(rng.normal(size=(3, 3)))[0].ravel()
    return (chain, 0.3 * rng.normal(size=7), lane_buffer(7), mus,
            np.stack([a @ a.T + np.eye(7)] * 3), 1, True, 0.01 * rng.normal(size=7), 0.05, True,
            ref, np.zeros(4))


def _ik_case() -> tuple[Any, ...]:
    """A fixed :func:`ik_clip_kernel` input (a reachable target near the measured pose)."""
    from tpc_hw.robot.ik import COUPLED_C, IkController
    from tpc_hw.robot.kinematics import ArmModel

    model = ArmModel("right")
    ik = IkController(model)
    q = np.array([-0.5, 0.5, 0.05, 0.8, 0.05, 0.05, 0.05])
    buf = lane_buffer(7)
    chain = np.ascontiguousarray(model.chain, dtype=float)
    v = lane_views(buf, 7)
    chain_pass_pose(chain, q, v["p"], v["R"], v["J"], v["R_w"], v["pose"])
    v["target"][:] = v["pose"]
    v["target"][:3] += (0.002, -0.003, 0.001)
    vmax = np.full(7, 0.1)  # the clip acts on some joints
    return (q, buf, 0.001, ik._params.copy(), np.ascontiguousarray(COUPLED_C, dtype=float),
            np.zeros(7), np.zeros(6), vmax, np.zeros(7))


def check_cycle_kernels() -> bool:
    """Make sure the cached fused kernels run today's callees (numba's cache sees only this
    file; :func:`tpc_hw.control.kernel_cache.check_fresh`); whether a stale copy was
    recompiled."""
    a = check_fresh(front_kernel, _front_case)
    b = check_fresh(ik_clip_kernel, _ik_case)
    return a or b


def warm() -> None:
    """Compile (or load from numba's cache) the fused kernels once per process, on the loop's
    argument types, and check the cached copies against today's callees."""
    if _WARM:
        return
    check_cycle_kernels()  # runs both compiled on the loop's types (7 joints, C order)
    _WARM.append(True)
