"""The TPC dataset D: demonstrations and corrected executions as 8-D rows [tau, pose].

Rows are 8-D: ``tau`` in seconds from the start of the motion, the end-effector position
``x, y, z`` in metres and its orientation as a unit quaternion ``w, x, y, z``, both in the frame
named by :attr:`Dataset.frame` (the robot root frame ``root_link`` unless re-expressed, see
:mod:`tpc_hw.policy.frames`). Every execution (demonstration or corrected execution) is
resampled to the same number of points ``n_points`` (002 Sec 2.4.2: "our demonstrations are
resampled to have an equal number of execution points"), so each row carries its time index
``tau_index`` in ``0..n_points-1`` and the id of the execution it came from.

Quaternions q and -q are the same rotation; the model is Euclidean, so all quaternions of a
dataset are kept in one hemisphere (sign chosen against the dataset's mean orientation, the
principal eigenvector of sum q q^T).

Every row has a weight (>= 0, frequency semantics: weight 2 counts as the row seen twice, see
:mod:`tpc_hw.policy.gmm`) and a source label (teacher, technique, task; seed 000). The dataset
is immutable: every operation returns a new one. Files are versioned ``.npz`` written atomically
through :mod:`tpc_hw.store` (no pickle).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from tpc_hw.policy.errors import PolicyError
from tpc_hw.store import load_arrays, save_arrays

FORMAT = "tpc-dataset"
VERSION = 1

#: Techniques named by seed 000 (how a data point was produced).
TECHNIQUES: tuple[str, ...] = (
    "teleoperation",
    "touchpad_correction",
    "skin_correction",
    "reuse",
    "mirroring",
)
#: Techniques whose rows belong to a corrected execution (the set D_c of 001 / w_C of 002).
CORRECTION_TECHNIQUES: frozenset[str] = frozenset({"touchpad_correction", "skin_correction"})


def register_technique(name: str, *, correction: bool) -> None:
    """Add a technique (a new correction source declares its own, e.g. ``"ft_correction"``);
    ``correction`` puts its rows in the corrected set D_c. Idempotent for the same flag."""
    global TECHNIQUES, CORRECTION_TECHNIQUES
    if not name.isidentifier():
        raise PolicyError(f"a technique name is an identifier, got {name!r}")
    if name in TECHNIQUES and (name in CORRECTION_TECHNIQUES) != correction:
        raise PolicyError(f"technique {name!r} is already registered with correction="
                          f"{not correction}")
    if name not in TECHNIQUES:
        TECHNIQUES = (*TECHNIQUES, name)
    if correction:
        CORRECTION_TECHNIQUES = CORRECTION_TECHNIQUES | {name}


@dataclass(frozen=True)
class Source:
    """Where a data point came from (seed 000): who taught, by which technique, for which task."""

    teacher: str = "unknown"
    technique: str = "teleoperation"
    task: str = "unknown"

    def __post_init__(self) -> None:
        if self.technique not in TECHNIQUES:
            raise PolicyError(f"unknown technique {self.technique!r}; expected one of {TECHNIQUES}")

    @property
    def is_correction(self) -> bool:
        """True for rows of a corrected execution (weighted by w_C in refinement)."""
        return self.technique in CORRECTION_TECHNIQUES


def as_source(source: Source | str | None) -> Source:
    """A :class:`Source` from a Source, a technique name, or None (teleoperation)."""
    if source is None:
        return Source()
    if isinstance(source, Source):
        return source
    if isinstance(source, str):
        return Source(technique=source)
    raise PolicyError(f"source must be a Source or a technique name, got {type(source).__name__}")


def mean_quaternion(q: np.ndarray) -> np.ndarray:
    """Mean orientation (wxyz) of quaternions q (N,4): principal eigenvector of sum q q^T.

    Sign-invariant (q and -q count the same). The sign of the result is chosen so that its dot
    product with the first quaternion is >= 0, which makes it deterministic.
    """
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    _, vecs = np.linalg.eigh(q.T @ q)
    ref = vecs[:, -1]
    return ref if ref @ q[0] >= 0.0 else -ref


def align_hemisphere(q: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """Flip quaternions (N,4, wxyz) so that q . ref >= 0; ``ref`` defaults to their mean."""
    q = np.array(q, dtype=float).reshape(-1, 4)
    if ref is None:
        ref = mean_quaternion(q)
    flip = q @ np.asarray(ref, dtype=float) < 0.0
    q[flip] *= -1.0
    return q


def resample_trajectory(rows: np.ndarray, n_points: int) -> np.ndarray:
    """Resample one execution (T,8) to ``n_points`` rows equally spaced in time.

    Position is interpolated linearly, orientation by slerp. ``tau`` is shifted so that the
    motion starts at 0 s; it must be strictly increasing. Returns (n_points, 8) with unit
    quaternions.
    """
    rows = np.asarray(rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != 8:
        raise PolicyError(f"an execution must be a (T, 8) array [tau, x, y, z, qw, qx, qy, qz], "
                          f"got shape {rows.shape}")
    if len(rows) < 2:
        raise PolicyError(f"an execution needs at least 2 rows to resample, got {len(rows)}")
    if not np.all(np.isfinite(rows)):
        raise PolicyError("an execution contains NaN or inf")
    if n_points < 2:
        raise PolicyError(f"n_points must be >= 2, got {n_points}")
    tau = rows[:, 0] - rows[0, 0]
    if np.any(np.diff(tau) <= 0.0):
        raise PolicyError("tau must be strictly increasing within an execution")
    norms = np.linalg.norm(rows[:, 4:8], axis=1)
    if np.any(norms < 1e-9):
        raise PolicyError("an execution contains a zero quaternion")
    t_new = np.linspace(0.0, tau[-1], n_points)
    out = np.empty((n_points, 8))
    out[:, 0] = t_new
    for d in range(1, 4):
        out[:, d] = np.interp(t_new, tau, rows[:, d])
    rot = Rotation.from_quat(rows[:, 4:8] / norms[:, None], scalar_first=True)
    q = Slerp(tau, rot)(t_new).as_quat(scalar_first=True)
    out[:, 4:8] = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


def _check_rows(points: np.ndarray) -> None:
    if points.ndim != 2 or points.shape[1] != 8:
        raise PolicyError(f"points must be (N, 8), got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise PolicyError("points contain NaN or inf")
    norms = np.linalg.norm(points[:, 4:8], axis=1)
    if len(points) and np.max(np.abs(norms - 1.0)) > 1e-6:
        raise PolicyError("quaternions (columns 4..7, wxyz) must have unit norm")


@dataclass(frozen=True, eq=False)
class Dataset:
    """The TPC dataset D (see the module docstring for units, frames and semantics).

    Attributes:
        points: (N, 8) rows [tau (s), x, y, z (m), qw, qx, qy, qz].
        weights: (N,) per-row weights >= 0.
        sources: N :class:`Source` labels, one per row.
        tau_index: (N,) time index of each row in its execution (0..n_points-1).
        execution: (N,) id of the execution each row came from.
        n_points: rows per execution.
        frame: frame the poses are expressed in ("root", "object:NAME", "hand:right", ...).
        arm: arm the poses belong to ("right" or "left").
        global_weight: (n_points,) the global weight function wbar(tau) of 001 (Heaviside
            refinement scheme), 0 until a corrected execution updates it.
        n_corrected: number of corrected execution sequences so far (N_s of 001).
    """

    points: np.ndarray
    weights: np.ndarray
    sources: tuple[Source, ...]
    tau_index: np.ndarray
    execution: np.ndarray
    n_points: int
    frame: str = "root"
    arm: str = "right"
    global_weight: np.ndarray = field(default=None)  # type: ignore[assignment]
    n_corrected: int = 0

    def __post_init__(self) -> None:
        pts = np.ascontiguousarray(self.points, dtype=float)
        _check_rows(pts)
        n = len(pts)
        w = np.ascontiguousarray(self.weights, dtype=float).reshape(-1)
        if len(w) != n:
            raise PolicyError(f"weights must be ({n},), got {len(w)}")
        if not np.all(np.isfinite(w)) or np.any(w < 0.0):
            raise PolicyError("weights must be finite and >= 0")
        if len(self.sources) != n:
            raise PolicyError(f"sources must have one label per row ({n}), got {len(self.sources)}")
        if not all(isinstance(s, Source) for s in set(self.sources)):
            raise PolicyError("sources must be Source labels")
        ti = np.asarray(self.tau_index, dtype=np.int64).reshape(-1)
        ex = np.asarray(self.execution, dtype=np.int64).reshape(-1)
        if len(ti) != n or len(ex) != n:
            raise PolicyError("tau_index and execution must have one entry per row")
        if n and (ti.min() < 0 or ti.max() >= self.n_points):
            raise PolicyError(f"tau_index must lie in 0..{self.n_points - 1}")
        gw = (np.zeros(self.n_points) if self.global_weight is None
              else np.asarray(self.global_weight, dtype=float).reshape(-1))
        if len(gw) != self.n_points:
            raise PolicyError(f"global_weight must be ({self.n_points},), got {len(gw)}")
        if self.arm not in ("right", "left"):
            raise PolicyError(f"arm must be 'right' or 'left', got {self.arm!r}")
        for name, arr in (("points", pts), ("weights", w), ("tau_index", ti),
                          ("execution", ex), ("global_weight", gw)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "sources", tuple(self.sources))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_demonstrations(
        cls,
        demonstrations: Sequence[np.ndarray],
        n_points: int = 200,
        source: Source | str | None = None,
        weight: float = 1.0,
        frame: str = "root",
        arm: str = "right",
    ) -> Dataset:
        """Build D from demonstrations, each a (T_i, 8) array; every one is resampled to
        ``n_points`` rows and all quaternions are put in one hemisphere."""
        if len(demonstrations) == 0:
            raise PolicyError("from_demonstrations needs at least one demonstration")
        src = as_source(source)
        blocks = [resample_trajectory(d, n_points) for d in demonstrations]
        pts = np.vstack(blocks)
        pts[:, 4:8] = align_hemisphere(pts[:, 4:8])
        n = len(pts)
        return cls(
            points=pts,
            weights=np.full(n, float(weight)),
            sources=(src,) * n,
            tau_index=np.tile(np.arange(n_points), len(blocks)),
            execution=np.repeat(np.arange(len(blocks)), n_points),
            n_points=n_points,
            frame=frame,
            arm=arm,
        )

    def add_execution(
        self, rows: np.ndarray, source: Source | str | None = None,
        weights: np.ndarray | float = 1.0,
    ) -> Dataset:
        """A new dataset with one more execution (T,8), resampled to ``n_points`` rows and put in
        this dataset's quaternion hemisphere. ``weights`` is a scalar or (n_points,)."""
        new = resample_trajectory(rows, self.n_points)
        ref = mean_quaternion(self.points[:, 4:8]) if len(self) else None
        new[:, 4:8] = align_hemisphere(new[:, 4:8], ref)
        w = np.broadcast_to(np.asarray(weights, dtype=float), (self.n_points,))
        src = as_source(source)
        ex_id = int(self.execution.max()) + 1 if len(self) else 0
        return dataclasses.replace(
            self,
            points=np.vstack([self.points, new]),
            weights=np.concatenate([self.weights, w]),
            sources=self.sources + (src,) * self.n_points,
            tau_index=np.concatenate([self.tau_index, np.arange(self.n_points)]),
            execution=np.concatenate([self.execution, np.full(self.n_points, ex_id)]),
        )

    def append(self, other: Dataset) -> Dataset:
        """D u other: rows of ``other`` (same n_points and frame) appended as new executions."""
        if other.n_points != self.n_points:
            raise PolicyError(f"cannot append a dataset of {other.n_points} points per execution "
                              f"to one of {self.n_points}")
        if other.frame != self.frame or other.arm != self.arm:
            raise PolicyError(f"cannot append data in frame {other.frame!r}/{other.arm} to "
                              f"{self.frame!r}/{self.arm}")
        pts = np.array(other.points)
        if len(self) and len(other):
            pts[:, 4:8] = align_hemisphere(pts[:, 4:8], mean_quaternion(self.points[:, 4:8]))
        offset = int(self.execution.max()) + 1 if len(self) else 0
        return dataclasses.replace(
            self,
            points=np.vstack([self.points, pts]),
            weights=np.concatenate([self.weights, other.weights]),
            sources=self.sources + other.sources,
            tau_index=np.concatenate([self.tau_index, other.tau_index]),
            execution=np.concatenate([self.execution, other.execution + offset]),
        )

    # ------------------------------------------------------------------ selection
    def __len__(self) -> int:
        return len(self.points)

    @property
    def n_executions(self) -> int:
        """Number of distinct executions in D."""
        return len(np.unique(self.execution))

    @property
    def is_correction(self) -> np.ndarray:
        """(N,) bool: the row belongs to a corrected execution (D_c)."""
        return np.array([s.is_correction for s in self.sources], dtype=bool)

    def source_mask(self, teacher: str | None = None, technique: str | None = None,
                    task: str | None = None) -> np.ndarray:
        """(N,) bool: rows whose source matches every label given (None matches anything).

        With :meth:`with_weights` this lets a policy weight data sources differently (seed 000).
        """
        keep = {s for s in set(self.sources)
                if (teacher is None or s.teacher == teacher)
                and (technique is None or s.technique == technique)
                and (task is None or s.task == task)}
        return np.array([s in keep for s in self.sources], dtype=bool)

    def at_tau_index(self, j: int) -> np.ndarray:
        """Row indices of D_s = {z^i in D : tau_index^i == j} (002 Sec 2.4.2), sorted."""
        if not 0 <= j < self.n_points:
            raise PolicyError(f"time index {j} outside 0..{self.n_points - 1}")
        return np.flatnonzero(self.tau_index == j)

    def subset(self, rows: np.ndarray) -> Dataset:
        """A dataset of the selected rows (indices or a boolean mask)."""
        idx = np.arange(len(self))[np.asarray(rows)]
        return dataclasses.replace(
            self, points=self.points[idx], weights=self.weights[idx],
            sources=tuple(self.sources[i] for i in idx), tau_index=self.tau_index[idx],
            execution=self.execution[idx])

    def with_weights(self, weights: np.ndarray) -> Dataset:
        """The same rows with new weights (N,)."""
        return dataclasses.replace(self, weights=weights)

    def with_points(self, points: np.ndarray, sources: Sequence[Source] | None = None) -> Dataset:
        """The same rows with new values (N,8) (and optionally new source labels)."""
        return dataclasses.replace(self, points=points,
                                   sources=self.sources if sources is None else tuple(sources))

    # ------------------------------------------------------------------ storage
    def save(self, path: str | Path) -> None:
        """Write D to a versioned ``.npz`` (atomic, no pickle)."""
        table = sorted(set(self.sources), key=lambda s: (s.teacher, s.technique, s.task))
        lookup = {s: i for i, s in enumerate(table)}
        src_table = np.array([[s.teacher, s.technique, s.task] for s in table], dtype=str)
        save_arrays(
            path, FORMAT, VERSION,
            {
                "points": self.points, "weights": self.weights,
                "tau_index": self.tau_index, "execution": self.execution,
                "global_weight": self.global_weight,
                "source_index": np.array([lookup[s] for s in self.sources], dtype=np.int64),
                "source_table": src_table.reshape(-1, 3),
            },
            {"n_points": self.n_points, "frame": self.frame, "arm": self.arm,
             "n_corrected": self.n_corrected},
        )

    @classmethod
    def load(cls, path: str | Path) -> Dataset:
        """Read a dataset written by :meth:`save`; raises StoreError or PolicyError."""
        meta, a = load_arrays(path, FORMAT, VERSION)
        table = [Source(str(t), str(k), str(s)) for t, k, s in a["source_table"].reshape(-1, 3)]
        return cls(
            points=a["points"], weights=a["weights"],
            sources=tuple(table[i] for i in a["source_index"]),
            tau_index=a["tau_index"], execution=a["execution"],
            n_points=int(meta["n_points"]), frame=str(meta["frame"]), arm=str(meta["arm"]),
            global_weight=a["global_weight"], n_corrected=int(meta["n_corrected"]),
        )
