"""Honest accuracy of the skin classifier: cross validation by whole touch, beside 003's frames.

003 §3.2 reports 10-fold cross validation over frames. The frames of one touch are strongly
correlated (consecutive 10 Hz snapshots of the same contact), so frame folds put nearly the same
sample in training and test and overstate how well a *new* touch is recognised. The headline
here uses folds by whole touch (scikit-learn's ``StratifiedGroupKFold`` with the example index as
group: no frame of a touch is in both training and test); 003's frame folds
(``StratifiedKFold``) are computed beside for comparison.

Both are reported as accuracy (share of frames right, dominated by the many null frames) and
balanced accuracy (mean recall over the classes, scikit-learn's ``balanced_accuracy_score``) of
the pooled out-of-fold predictions (each frame predicted once, by the fold that held it out);
``slide_balanced`` is the mean recall over the slide classes forward, back, roll_out, roll_in.
The confusion matrix is that of the touch folds. :func:`plot_confusion` draws it (matplotlib,
Agg backend).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sklearn.metrics import balanced_accuracy_score, confusion_matrix
from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

from tpc_hw.tactile.bias import N_CLASSES
from tpc_hw.tactile.classifier import CLASS_NAMES, channel_mask, episode_features
from tpc_hw.tactile.features import FeatureParams
from tpc_hw.tactile.motion import MotionParams
from tpc_hw.tactile.som import BatchSOM, SomParams

SLIDE_CLASSES = (0, 1, 6, 7)
"""forward, back, roll_out, roll_in: the classes that need the touch's time course (003)."""


def touch_folds(y: np.ndarray, groups: np.ndarray, n_folds: int = 10,
                seed: int = 0) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(train, test) frame indices of folds by whole touch (``groups``: touch index per frame).

    Stratified by class as far as whole touches allow; raises ValueError if there are fewer
    touches than folds. No touch ever has frames on both sides (checked)."""
    groups = np.asarray(groups)
    if len(np.unique(groups)) < n_folds:
        raise ValueError(f"{len(np.unique(groups))} touches cannot fill {n_folds} folds")
    split = StratifiedGroupKFold(n_folds, shuffle=True, random_state=seed)
    for tr, te in split.split(np.zeros(len(y)), y, groups):
        if np.intersect1d(groups[tr], groups[te]).size:  # pragma: no cover - sklearn's contract
            raise RuntimeError("a touch has frames in both training and test")
        yield tr, te


def frame_folds(y: np.ndarray, n_folds: int = 10,
                seed: int = 0) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(train, test) frame indices of 003's stratified folds over frames."""
    yield from StratifiedKFold(n_folds, shuffle=True, random_state=seed).split(
        np.zeros(len(y)), y)


def _predict_folds(F: np.ndarray, y: np.ndarray, groups: np.ndarray, som: SomParams,
                   folds: Iterator[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, ...]:
    """Out-of-fold predictions and per-fold (accuracy, balanced accuracy, touches right)."""
    pred = np.full(len(y), -1, dtype=np.int64)
    per = []
    for tr, te in folds:
        m = BatchSOM(som).fit(F[tr])
        m.label_nodes(F[tr], y[tr], N_CLASSES)
        p = pred[te] = m.predict(F[te])
        per.append((float((p == y[te]).mean()), balanced_accuracy(y[te], p),
                    examples_recognised(p, y[te], groups[te])))
    acc, bal, ex = (np.asarray(c) for c in zip(*per, strict=True))
    return pred, acc, bal, ex


@dataclass
class TouchEvaluation:
    """Cross-validated metrics; ``confusion[i, j]``: frames of class i predicted j (touch folds)."""

    touch_acc: float
    touch_balanced: float
    touch_fold_acc: np.ndarray
    touch_fold_balanced: np.ndarray
    touch_fold_examples: np.ndarray
    slide_balanced: float
    frame_acc: float
    frame_balanced: float
    frame_fold_acc: np.ndarray
    frame_fold_balanced: np.ndarray
    confusion: np.ndarray
    examples_right: float
    """Share of held-out touches whose non-null predictions are mostly their class."""
    n_folds: int
    n_frames: int
    n_touches: int

    def lines(self) -> list[str]:
        """The accuracy lines of a report: touch folds (headline), frame folds beside."""
        k = self.n_folds
        return [
            f"folds by whole touch ({k}-fold, {self.n_touches} touches, {self.n_frames} frames): "
            f"accuracy {100 * self.touch_acc:.1f} % (folds {100 * self.touch_fold_acc.mean():.1f}"
            f" +- {100 * self.touch_fold_acc.std():.1f}), balanced {100 * self.touch_balanced:.1f}"
            f" %, slide classes {100 * self.slide_balanced:.1f} %, touches recognised "
            f"{100 * self.examples_right:.1f} %",
            f"frame folds (003's protocol, frames of a touch on both sides, {k}-fold): accuracy "
            f"{100 * self.frame_acc:.1f} % (folds {100 * self.frame_fold_acc.mean():.1f} +- "
            f"{100 * self.frame_fold_acc.std():.1f}), balanced {100 * self.frame_balanced:.1f} %",
        ]


def evaluate_features(F: np.ndarray, y: np.ndarray, groups: np.ndarray,
                      som: SomParams | None = None, n_folds: int = 10, seed: int = 0,
                      frames_too: bool = True) -> TouchEvaluation:
    """Cross-validate the SOM on feature rows ``F`` (n, d), labels ``y``, touch index ``groups``.

    ``frames_too=False`` skips the frame folds (their fields are then NaN)."""
    F = np.asarray(F, dtype=np.float64)
    y = np.asarray(y, dtype=np.int64)
    groups = np.asarray(groups)
    som = som or SomParams()
    pred, accs, bals, exs = _predict_folds(F, y, groups, som,
                                           touch_folds(y, groups, n_folds, seed))
    present = np.flatnonzero(np.bincount(y, minlength=N_CLASSES))
    cm = confusion_matrix(y, pred, labels=np.arange(N_CLASSES))
    recall = np.diag(cm) / np.maximum(cm.sum(1), 1)
    slides = [c for c in SLIDE_CLASSES if c in present]
    if frames_too:
        fpred, faccs, fbals, _ = _predict_folds(F, y, groups, som, frame_folds(y, n_folds, seed))
        f_acc, f_bal = float((fpred == y).mean()), balanced_accuracy(y, fpred)
    else:
        faccs = fbals = np.full(1, np.nan)
        f_acc, f_bal = float("nan"), float("nan")
    return TouchEvaluation(
        touch_acc=float((pred == y).mean()),
        touch_balanced=balanced_accuracy(y, pred),
        touch_fold_acc=accs,
        touch_fold_balanced=bals,
        touch_fold_examples=exs,
        slide_balanced=float(recall[slides].mean()) if slides else float("nan"),
        frame_acc=f_acc,
        frame_balanced=f_bal,
        frame_fold_acc=faccs,
        frame_fold_balanced=fbals,
        confusion=cm,
        examples_right=examples_recognised(pred, y, groups),
        n_folds=n_folds,
        n_frames=len(y),
        n_touches=len(np.unique(groups)),
    )


def balanced_accuracy(y: np.ndarray, pred: np.ndarray) -> float:
    """Mean recall over the classes present in ``y`` (scikit-learn's ``balanced_accuracy_score``
    without its warning when a fold predicts a class it does not hold)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return float(balanced_accuracy_score(y, pred))


def examples_recognised(pred: np.ndarray, y: np.ndarray, groups: np.ndarray) -> float:
    """Share of touches whose non-null predictions are mostly their class (what a correction
    needs); a touch predicted all null counts as wrong."""
    null = N_CLASSES - 1
    right = []
    for g in np.unique(groups):
        sel = groups == g
        cls = y[sel][y[sel] != null]
        if not len(cls):
            continue
        p = pred[sel][pred[sel] != null]
        right.append(bool(len(p)) and int(np.bincount(p, minlength=N_CLASSES).argmax()) == cls[0])
    return float(np.mean(right)) if right else float("nan")


def evaluate_by_touch(raws: Sequence[np.ndarray], labels: Sequence[np.ndarray],
                      features: FeatureParams, *, som: SomParams | None = None,
                      layout: np.ndarray | None = None, motion: MotionParams | None = None,
                      mask: np.ndarray | None = None, n_folds: int = 10,
                      seed: int = 0) -> TouchEvaluation:
    """Cross-validate the classifier on touches ``raws[k]`` (T_k, n_taxels) uint8 with
    ``labels[k]`` (T_k,), each recording one touch (its group). ``layout``: taxel positions
    (n_taxels, 3) m, for the motion features; ``mask`` default: :func:`channel_mask`."""
    if len(raws) != len(labels) or not raws:
        raise ValueError("need one label array per recording, and at least one recording")
    if mask is None:
        mask = channel_mask(np.concatenate(raws))
    F = np.concatenate(episode_features(raws, mask, features, layout, motion))
    y = np.concatenate([np.asarray(lab, dtype=np.int64) for lab in labels])
    groups = np.concatenate([np.full(len(r), k) for k, r in enumerate(raws)])
    return evaluate_features(F, y, groups, som, n_folds, seed)


def plot_confusion(matrix: np.ndarray, labels: Sequence[str], path: str | Path,
                   title: str = "skin classifier, folds by whole touch") -> Path:
    """Save the confusion matrix as a PNG: rows true class, columns predicted, each row
    coloured by its share (recall) and annotated with frame counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    M = np.asarray(matrix, dtype=np.float64)
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] != len(labels):
        raise ValueError(f"expected a square matrix matching {len(labels)} labels, got {M.shape}")
    share = M / np.maximum(M.sum(1, keepdims=True), 1.0)
    n = len(labels)
    fig, ax = plt.subplots(figsize=(1.0 + 0.75 * n, 0.8 + 0.65 * n))
    im = ax.imshow(share, cmap="Blues", vmin=0.0, vmax=1.0)
    for i in range(n):
        for j in range(n):
            if M[i, j] > 0:
                ax.text(j, i, f"{int(M[i, j])}", ha="center", va="center", fontsize=8,
                        color="white" if share[i, j] > 0.55 else "black")
    ax.set_xticks(range(n), labels, rotation=45, ha="right")
    ax.set_yticks(range(n), labels)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true (frames)")
    ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="share of the true class")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


CLASS_LABELS: tuple[str, ...] = CLASS_NAMES
"""Axis labels for :func:`plot_confusion` (the classes in label order)."""
