"""Tactile Policy Correction: policy derivation, delta_lambda, refinement, reuse, mirroring.

A :class:`Policy` wraps a GMM over rows [tau (s), x, y, z (m), qw, qx, qy, qz] in the frame
``policy.frame`` (the robot root frame ``root_link`` by default) and predicts the pose mean and
covariance by GMR (:mod:`tpc_hw.policy.gmr`). The algorithm (002 Algorithm 1):

- :func:`derive` is policyDerivation(D): weighted EM + BIC over K.
- :func:`delta_lambda` is the offset of 002 eq 2.3-2.5 that lets an execution keep its own pose
  within lambda_max standard deviations of the regression mean.
- :func:`refine` adds a corrected execution to D with the weights w_C, w_D of 002 eq 2.1-2.2
  (default) or with 001's Heaviside global weight (option) and rederives.
- :func:`reuse` shifts the points of D at each time index by the accumulated correction
  (002 Sec 2.4.2) and derives a new policy; it refuses executions that did not follow the
  regression mean.
- :func:`mirror_dataset` / :func:`mirror_policy` reflect a right-arm policy through the robot's
  sagittal plane (y = 0 of ``root_link``) to a left-arm one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tpc_hw.policy.dataset import (
    Dataset,
    Source,
    align_hemisphere,
    mean_quaternion,
    resample_trajectory,
)
from tpc_hw.policy.errors import PolicyError, ReuseRefusedError
from tpc_hw.policy.frames import quat_right_matrix, transform_gmm
from tpc_hw.policy.gmm import GMM, select_by_bic
from tpc_hw.policy.gmr import COVARIANCE_FORMS, conditioner
from tpc_hw.store import load_arrays, save_arrays

FORMAT = "tpc-policy"
VERSION = 1
LAMBDA_MAX = 2.0
REFINE_SCHEMES = ("wC", "heaviside")

#: End-effector frame flip c of the mirrored arm: left = mirror(right) * c. Measured on
#: icub-models (iCubGazeboV2_5) with pinocchio: ``l_hand_dh_frame`` (the end effector of
#: tpc_hw.robot.kinematics.ArmModel, the default here) is the reflected ``r_hand_dh_frame``
#: turned by pi about its x axis; the URDF ``l_hand`` frame the reflected ``r_hand`` turned by
#: pi about z.
HAND_FRAME_FLIP: dict[str, tuple[float, float, float, float]] = {
    "hand": (0.0, 0.0, 0.0, 1.0),
    "hand_dh": (0.0, 1.0, 0.0, 0.0),
    "none": (1.0, 0.0, 0.0, 0.0),
}


@dataclass(eq=False)
class Policy:
    """A TPC policy: GMM over [tau, pose] plus what is needed to execute it.

    Attributes:
        gmm: the mixture over rows [tau (s), x, y, z (m), qw, qx, qy, qz].
        duration_s: execution length in s; :meth:`predict` clamps tau to [0, duration_s].
        n_points: points per execution of the dataset it was derived from.
        frame: frame of the poses ("root", "object:NAME", "hand:right").
        arm: "right" or "left".
        covariance: GMR covariance form, "mixture" (exact) or "paper" (002: sum beta^2 S).
    """

    gmm: GMM
    duration_s: float
    n_points: int = 200
    frame: str = "root"
    arm: str = "right"
    covariance: str = "mixture"

    def __post_init__(self) -> None:
        if self.gmm.n_features != 8:
            raise PolicyError(f"a policy GMM is over 8 columns, got {self.gmm.n_features}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise PolicyError(f"duration_s must be > 0, got {self.duration_s}")
        if self.covariance not in COVARIANCE_FORMS:
            raise PolicyError(f"covariance must be one of {COVARIANCE_FORMS}")
        self._cond = conditioner(self.gmm)

    def predict(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """GMR at tau (s, clamped to [0, duration_s]): mean (7,) unit quaternion, cov (7,7)."""
        if not 0.0 <= tau <= self.duration_s:
            if tau != tau:
                raise PolicyError("tau is NaN")
            tau = 0.0 if tau < 0.0 else self.duration_s
        return self._cond.step(float(tau), self.covariance)

    def predict_batch(self, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GMR at times taus (T,) (clamped): means (T,7), covariances (T,7,7)."""
        t = np.asarray(taus, dtype=float).reshape(-1)
        if np.isnan(t).any():
            raise PolicyError("taus contain NaN")
        return self._cond.batch(np.clip(t, 0.0, self.duration_s), self.covariance)

    @property
    def n_components(self) -> int:
        return self.gmm.n_components

    def save(self, path: str | Path) -> None:
        """Write the policy to a versioned ``.npz`` (atomic, no pickle)."""
        save_arrays(path, FORMAT, VERSION, self.gmm.to_arrays(),
                    {"duration_s": self.duration_s, "n_points": self.n_points,
                     "frame": self.frame, "arm": self.arm, "covariance": self.covariance,
                     "gmm": self.gmm.to_meta()})

    @classmethod
    def load(cls, path: str | Path) -> Policy:
        meta, arrays = load_arrays(path, FORMAT, VERSION)
        return cls(GMM.from_arrays(arrays, meta.get("gmm", {})),
                   duration_s=float(meta["duration_s"]), n_points=int(meta["n_points"]),
                   frame=str(meta["frame"]), arm=str(meta["arm"]),
                   covariance=str(meta["covariance"]))


@dataclass
class Execution:
    """One execution of a policy, as recorded by the TPC loop.

    Attributes:
        taus: (T,) s from the start of the execution, strictly increasing.
        poses: (T,7) executed poses z_phi^t (m, wxyz) in the policy frame.
        deltas: (T,7) accumulated correction delta^t (sum of delta_eps so far).
        corrected: (T,) True where a correction was being applied at that step.
        followed_mean: True if the execution followed the regression mean exactly
            (delta_lambda off), the condition for reuse.
        source: label of the corrected rows (technique touchpad_correction by default).
    """

    taus: np.ndarray
    poses: np.ndarray
    deltas: np.ndarray
    corrected: np.ndarray
    followed_mean: bool
    source: Source | None = None

    def __post_init__(self) -> None:
        self.taus = np.asarray(self.taus, dtype=float).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=float)
        self.deltas = np.asarray(self.deltas, dtype=float)
        self.corrected = np.asarray(self.corrected, dtype=bool).reshape(-1)
        t = len(self.taus)
        if (self.poses.shape != (t, 7) or self.deltas.shape != (t, 7)
                or self.corrected.shape != (t,)):
            raise PolicyError(f"execution shapes: taus ({t},), poses/deltas ({t}, 7), corrected "
                              f"({t},); got {self.poses.shape}, {self.deltas.shape}, "
                              f"{self.corrected.shape}")
        if t < 2 or np.any(np.diff(self.taus) <= 0.0):
            raise PolicyError("an execution needs >= 2 steps with strictly increasing taus")
        if not (np.all(np.isfinite(self.poses)) and np.all(np.isfinite(self.deltas))):
            raise PolicyError("execution poses/deltas contain NaN or inf")

    @property
    def rows(self) -> np.ndarray:
        """(T,8) rows [tau, pose], tau from 0."""
        return np.hstack([(self.taus - self.taus[0])[:, None], self.poses])


# ---------------------------------------------------------------------- derivation
def _duration(dataset: Dataset) -> float:
    last = dataset.tau_index == dataset.n_points - 1
    w = dataset.weights[last]
    if w.sum() > 0.0:
        return float(w @ dataset.points[last, 0] / w.sum())
    return float(dataset.points[:, 0].max())


def derive(dataset: Dataset, k_range: Iterable[int] = range(1, 11), seed: int = 0,
           covariance: str = "mixture", **fit_kwargs) -> Policy:
    """policyDerivation(D): weighted EM for each K in k_range, the lowest BIC kept.

    ``duration_s`` is the weighted mean duration of D's executions.
    """
    if len(dataset) == 0:
        raise PolicyError("cannot derive a policy from an empty dataset")
    gmm = select_by_bic(dataset.points, dataset.weights, k_range, seed=seed, **fit_kwargs)
    return Policy(gmm, duration_s=_duration(dataset), n_points=dataset.n_points,
                  frame=dataset.frame, arm=dataset.arm, covariance=covariance)


# ---------------------------------------------------------------------- delta_lambda
def deviation(mu: np.ndarray, sigma: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, float]:
    """Delta = z - mu (z's quaternion taken in mu's hemisphere) and lambda = ||Sigma^-1/2 Delta||
    (002 eq 2.5; lambda^2 = Delta^T Sigma^-1 Delta, the number of standard deviations)."""
    z = np.asarray(z, dtype=float)
    mu = np.asarray(mu, dtype=float)
    if z.shape != (7,) or mu.shape != (7,) or np.shape(sigma) != (7, 7):
        raise PolicyError("deviation needs mu (7,), Sigma (7,7), z (7,)")
    q = z[3:]
    if q @ mu[3:] < 0.0:
        z = np.concatenate([z[:3], -q])
    delta = z - mu
    try:
        lam2 = float(delta @ np.linalg.solve(sigma, delta))
    except np.linalg.LinAlgError as exc:
        raise PolicyError("GMR covariance is singular; cannot scale the deviation") from exc
    if not math.isfinite(lam2):
        raise PolicyError("pose or GMR prediction contains NaN or inf")
    return delta, math.sqrt(max(lam2, 0.0))


def delta_lambda(mu: np.ndarray, sigma: np.ndarray, z: np.ndarray,
                 lambda_max: float = LAMBDA_MAX) -> np.ndarray:
    """Offset delta_lambda (7,) of 002 eq 2.4: Delta if lambda <= lambda_max, else Delta
    scaled onto the lambda_max envelope. The target is zhat = mu + delta_lambda (eq 2.3)."""
    if not lambda_max >= 0.0:
        raise PolicyError(f"lambda_max must be >= 0, got {lambda_max}")
    delta, lam = deviation(mu, sigma, z)
    if lam <= lambda_max:
        return delta
    return delta * (lambda_max / lam)


def target_pose(mu: np.ndarray, sigma: np.ndarray, z: np.ndarray,
                lambda_max: float = LAMBDA_MAX) -> np.ndarray:
    """zhat = mu + delta_lambda (002 eq 2.3) with its quaternion renormalised (7,)."""
    zh = np.asarray(mu, dtype=float) + delta_lambda(mu, sigma, z, lambda_max)
    zh[3:] /= np.linalg.norm(zh[3:])
    return zh


# ---------------------------------------------------------------------- refinement
def _half_logdet(sigmas: np.ndarray) -> np.ndarray:
    sign, logdet = np.linalg.slogdet(sigmas)
    if np.any(sign <= 0):
        raise PolicyError("GMR covariance not positive definite")
    return 0.5 * logdet


def refinement_weights(policy: Policy, taus: np.ndarray) -> np.ndarray:
    """w_C(tau) of 002 eq 2.1 for times taus (T,): 1 - |S(tau)|^1/2 / (2 Sigma_max), Sigma_max
    the max of |S|^1/2 over the policy's duration (computed in the log domain). w_D = 1 - w_C."""
    taus = np.asarray(taus, dtype=float).reshape(-1)
    grid = np.linspace(0.0, policy.duration_s, max(policy.n_points, 2))
    h = _half_logdet(policy.predict_batch(np.concatenate([grid, taus]))[1])
    return 1.0 - 0.5 * np.exp(h[len(grid):] - h.max())


def refine(policy: Policy, dataset: Dataset, execution: Execution, scheme: str = "wC",
           k_range: Iterable[int] = range(1, 11), seed: int = 0, **fit_kwargs
           ) -> tuple[Policy, Dataset]:
    """Refinement (002 Sec 2.4.1): D <- D u {(z^t, w^t)} and pi <- policyDerivation(D).

    The execution is resampled to ``dataset.n_points`` rows and labelled ``execution.source``
    (technique touchpad_correction by default). Schemes:

    - ``"wC"`` (002 eq 2.1-2.2): the new rows get w_C(tau) and the demonstrated rows of D
      (every row not from a corrected execution) get w_D(tau) = 1 - w_C(tau), both from the
      covariance envelope of ``policy``; rows of earlier corrected executions keep theirs.
    - ``"heaviside"`` (001 Fig 3): wbar(tau) <- (H(tau - tau_c) + N_s wbar(tau)) / (N_s + 1)
      with tau_c the first corrected step; D rows get (1 - N/(N+N_c)) (1 - wbar), D_c rows
      (1 - N_c/(N+N_c)) wbar, N and N_c the row counts of D and D_c.

    Raises PolicyError if the execution received no correction.
    """
    if scheme not in REFINE_SCHEMES:
        raise PolicyError(f"scheme must be one of {REFINE_SCHEMES}, got {scheme!r}")
    if policy.frame != dataset.frame or policy.arm != dataset.arm:
        raise PolicyError("policy and dataset are in different frames or arms")
    if not execution.corrected.any():
        raise PolicyError("the execution received no correction; nothing to refine with")
    source = execution.source or Source(technique="touchpad_correction")
    if not source.is_correction:
        raise PolicyError(f"refinement rows need a correction technique, got {source.technique}")
    rows = resample_trajectory(execution.rows, dataset.n_points)
    grown = dataset.add_execution(rows, source=source, weights=1.0)
    w = np.array(grown.weights)
    is_c = grown.is_correction
    new = np.arange(len(dataset), len(grown))
    if scheme == "wC":
        wc_new = refinement_weights(policy, rows[:, 0])
        w[new] = wc_new
        demo = np.flatnonzero(~is_c)
        w[demo] = 1.0 - refinement_weights(policy, grown.points[demo, 0])
        grown = grown.with_weights(w)
    else:
        t_rel = execution.taus - execution.taus[0]
        tau_c = t_rel[np.argmax(execution.corrected)]
        j_c = int(np.ceil(tau_c / t_rel[-1] * (dataset.n_points - 1) - 1e-9))
        heav = (np.arange(dataset.n_points) >= j_c).astype(float)
        ns = dataset.n_corrected
        wbar = (heav + ns * dataset.global_weight) / (ns + 1)
        n_d, n_c = int((~is_c).sum()), int(is_c.sum())
        frac_d, frac_c = n_d / (n_d + n_c), n_c / (n_d + n_c)
        wb = wbar[grown.tau_index]
        w = np.where(is_c, (1.0 - frac_c) * wb, (1.0 - frac_d) * (1.0 - wb))
        grown = dataclasses.replace(grown, weights=w, global_weight=wbar, n_corrected=ns + 1)
    new_policy = derive(grown, k_range, seed=seed, covariance=policy.covariance, **fit_kwargs)
    return new_policy, grown


# ---------------------------------------------------------------------- reuse
def reuse(policy: Policy, dataset: Dataset, execution: Execution,
          k_range: Iterable[int] = range(1, 11), seed: int = 0, task: str | None = None,
          **fit_kwargs) -> tuple[Policy, Dataset]:
    """Reuse (002 Sec 2.4.2): for each time index j, D_s = {z^i : tau_index^i == j} is shifted by
    the accumulated correction delta at that index, and a new policy pi' is derived; ``policy``
    and ``dataset`` are left untouched. The execution's deltas are resampled to n_points over
    its duration. Shifted rows are relabelled technique "reuse" (task ``task`` if given).

    Raises ReuseRefusedError for an execution that did not follow the regression mean.
    """
    if not execution.followed_mean:
        raise ReuseRefusedError(
            "reuse needs an execution that followed the regression mean exactly (delta_lambda "
            "off, 002 Sec 2.4.2): a correction made away from the mean would shift every point "
            "of D at that time by an offset meant for another place. Re-run with "
            "lambda_max = 0, or use refine().")
    if policy.frame != dataset.frame or policy.arm != dataset.arm:
        raise PolicyError("policy and dataset are in different frames or arms")
    t_rel = execution.taus - execution.taus[0]
    grid = np.linspace(0.0, t_rel[-1], dataset.n_points)
    deltas = np.column_stack([np.interp(grid, t_rel, execution.deltas[:, c]) for c in range(7)])
    shift = deltas[dataset.tau_index]                                   # (N, 7)
    pts = np.array(dataset.points)
    ref = mean_quaternion(pts[:, 4:])
    pts[:, 1:] += shift
    norms = np.linalg.norm(pts[:, 4:], axis=1)
    if np.any(norms < 1e-6):
        raise PolicyError("a correction cancels a quaternion; corrections are too large")
    pts[:, 4:] /= norms[:, None]
    pts[:, 4:] = align_hemisphere(pts[:, 4:], ref)
    moved = np.any(shift != 0.0, axis=1)
    sources = [Source(s.teacher, "reuse", task or s.task) if m else s
               for s, m in zip(dataset.sources, moved, strict=True)]
    shifted = dataset.with_points(pts, sources)
    new_policy = derive(shifted, k_range, seed=seed, covariance=policy.covariance, **fit_kwargs)
    return new_policy, shifted


# ---------------------------------------------------------------------- mirroring
def _mirror_matrix(hand_frame: str) -> np.ndarray:
    """(8,8) linear map of rows [tau, p, q] through the sagittal plane y = 0 of root_link:
    p -> diag(1,-1,1) p, q -> S(q) * c with S(w,x,y,z) = (w,-x,y,-z) (the rotation
    M R M, M = diag(1,-1,1)) and c the hand-frame flip of HAND_FRAME_FLIP."""
    if hand_frame not in HAND_FRAME_FLIP:
        raise PolicyError(f"hand_frame must be one of {tuple(HAND_FRAME_FLIP)}")
    A = np.zeros((8, 8))
    A[0, 0] = 1.0
    A[1:4, 1:4] = np.diag([1.0, -1.0, 1.0])
    A[4:, 4:] = quat_right_matrix(np.array(HAND_FRAME_FLIP[hand_frame])) @ np.diag(
        [1.0, -1.0, 1.0, -1.0])
    return A


def _other_arm(arm: str) -> str:
    return "left" if arm == "right" else "right"


def mirror_dataset(dataset: Dataset, hand_frame: str = "hand_dh") -> Dataset:
    """The dataset of the other arm, reflected through the robot's sagittal plane (root frame
    only). Rows are relabelled technique "mirroring". Mirroring twice gives D back."""
    if dataset.frame != "root":
        raise PolicyError(f"mirroring is defined in the root frame, dataset is in {dataset.frame}")
    A = _mirror_matrix(hand_frame)
    pts = dataset.points @ A.T
    pts[:, 4:] = align_hemisphere(pts[:, 4:], mean_quaternion(pts[:, 4:]))
    sources = [Source(s.teacher, "mirroring", s.task) for s in dataset.sources]
    return dataclasses.replace(dataset, points=pts, sources=tuple(sources),
                               arm=_other_arm(dataset.arm))


def mirror_policy(policy: Policy, hand_frame: str = "hand_dh") -> Policy:
    """The policy of the other arm: its GMM reflected exactly (means and covariances) through
    the sagittal plane. Mirroring twice gives the original back."""
    if policy.frame != "root":
        raise PolicyError(f"mirroring is defined in the root frame, policy is in {policy.frame}")
    gmm = transform_gmm(policy.gmm, _mirror_matrix(hand_frame), np.zeros(8))
    return dataclasses.replace(policy, gmm=gmm, arm=_other_arm(policy.arm))
