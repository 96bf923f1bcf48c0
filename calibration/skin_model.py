"""``tpc-hw calibrate skin-model``: channel mask, feature-parameter search, final classifier.

Seed 003 §3.2: classifier accuracy depends heavily on the feature parameters (80.2 +- 0.2 % to
95.6 +- 0.7 %, 10-fold cross validation, h in [5, 15], a_w in [0, 1], a_v in [0.0001, 1]). This
module reproduces that procedure on a labelled recording (:mod:`tpc_hw.tactile.dataset`):

1. mask the channels never activated during data gathering
   (:func:`~tpc_hw.tactile.classifier.channel_mask`);
2. for every (h, a_w, a_v) of a grid, compute the features of each recording once (with the
   touch's motion features, :mod:`tpc_hw.tactile.motion`, when the recording holds the skin's
   layout), then cross-validate the SOM classifier twice (:mod:`tpc_hw.tactile.evaluation`):
   by whole touch (``StratifiedGroupKFold``, no frame of a touch in both training and test:
   the headline) and, as 003 did, over frames (``StratifiedKFold``), fixed seed;
3. report accuracy and balanced accuracy of both per grid point; ``groups`` says which one
   ``mean``/``std`` (and the ``accuracy`` selection) refer to: ``"episode"`` (default, by whole
   touch) or ``"frame"`` (003's protocol);
4. train the final classifier on all data at the best point and save it.

The prediction bias (Description 2) is a run-time filter and is not part of the cross
validation (it needs the frames in time order); its parameters are stored with the model.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from sklearn.metrics import balanced_accuracy_score

from tpc_hw.tactile.bias import N_CLASSES, BiasParams
from tpc_hw.tactile.classifier import SkinClassifier, channel_mask, episode_features, train
from tpc_hw.tactile.dataset import Recording
from tpc_hw.tactile.evaluation import (
    TouchEvaluation,
    evaluate_features,
    examples_recognised,
    frame_folds,
    touch_folds,
)
from tpc_hw.tactile.features import FeatureParams
from tpc_hw.tactile.motion import MotionParams
from tpc_hw.tactile.som import BatchSOM, SomParams


@dataclass(frozen=True)
class SearchGrid:
    """Values tried for each feature parameter (the full grid is their product)."""

    h: tuple[int, ...] = (5, 10, 15)
    a_w: tuple[float, ...] = (0.0, 0.05, 0.3, 1.0)
    a_v: tuple[float, ...] = (0.0001, 0.05, 0.2, 0.5, 1.0)

    def points(self) -> list[FeatureParams]:
        prod = itertools.product(self.h, self.a_w, self.a_v)
        return [FeatureParams(h, a_w, a_v) for h, a_w, a_v in prod]


COARSE_GRID = SearchGrid(h=(5, 15), a_w=(0.0, 0.3), a_v=(0.0001, 0.3))
"""A small grid for tests and quick checks."""


@dataclass
class CvResult:
    params: FeatureParams
    fold_acc: np.ndarray
    fold_balanced: np.ndarray | None = None
    """Per-fold balanced accuracy (mean recall over the classes present): frames of the short
    slide classes count as much as the many null frames."""

    fold_touch: np.ndarray | None = None
    """Per-fold touch accuracy (``groups="episode"`` only): a held-out example counts as right
    when the majority of its non-null predictions is its class (what a correction needs)."""

    evaluation: TouchEvaluation | None = None
    """Both protocols at this point: folds by whole touch and 003's frame folds."""

    @property
    def touch(self) -> float:
        return float("nan") if self.fold_touch is None else float(self.fold_touch.mean())

    @property
    def balanced(self) -> float:
        return float("nan") if self.fold_balanced is None else float(self.fold_balanced.mean())

    @property
    def mean(self) -> float:
        return float(self.fold_acc.mean())

    @property
    def std(self) -> float:
        return float(self.fold_acc.std())


@dataclass
class SearchResult:
    results: list[CvResult]
    n_frames: int
    n_channels: int
    n_episodes: int
    seconds: float
    folds: int
    groups: str
    extra: dict[str, float] = field(default_factory=dict)
    select: str = "accuracy"
    """What ``best`` maximises: ``accuracy`` (of the ``groups`` folds), ``balanced`` (balanced
    accuracy by whole touch) or ``touch`` (share of held-out examples recognised)."""
    motion: bool = False
    """Whether the features include the touch's motion (the recording had a layout)."""

    def score(self, r: CvResult) -> float:
        if self.select == "balanced" and r.evaluation is not None:
            return r.evaluation.touch_balanced
        return r.touch if self.select == "touch" else r.mean

    @property
    def best(self) -> CvResult:
        return max(self.results, key=lambda r: (self.score(r), r.mean, -r.std))

    @property
    def worst(self) -> CvResult:
        return min(self.results, key=lambda r: (self.score(r), r.mean))


def training_data(rec: Recording) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """(raws, labels, episode index per frame) of the usable episodes of a recording."""
    eps = rec.usable()
    if not eps:
        raise ValueError("the recording holds no usable (accepted) example")
    raws = [e.clean_raw() for e in eps]
    labels = [e.labels() for e in eps]
    groups = np.concatenate([np.full(len(e.t_ns), e.index) for e in eps])
    return raws, labels, groups


def cross_validate(F: np.ndarray, y: np.ndarray, som: SomParams, n_folds: int = 10,
                   groups: np.ndarray | None = None, seed: int = 0,
                   balanced: list[float] | None = None,
                   touch: list[float] | None = None) -> np.ndarray:
    """Fold accuracies of the SOM classifier on features ``F`` (n, d) and labels ``y`` (n,).

    ``balanced``: if given, the per-fold balanced accuracies are appended to it. ``touch``:
    with ``groups`` (example index per frame), per-fold touch accuracies are appended."""
    split = (frame_folds(y, n_folds, seed) if groups is None
             else touch_folds(y, groups, n_folds, seed))
    acc = []
    for tr, te in split:
        m = BatchSOM(som).fit(F[tr])
        m.label_nodes(F[tr], y[tr], N_CLASSES)
        pred = m.predict(F[te])
        acc.append(float((pred == y[te]).mean()))
        if balanced is not None:
            balanced.append(float(balanced_accuracy_score(y[te], pred)))
        if touch is not None and groups is not None:
            touch.append(touch_accuracy(pred, y[te], groups[te]))
    return np.asarray(acc)


def touch_accuracy(pred: np.ndarray, y: np.ndarray, groups: np.ndarray) -> float:
    """Fraction of examples whose non-null predictions are mostly their class."""
    return examples_recognised(pred, y, groups)


def search(rec: Recording, grid: SearchGrid | None = None, som: SomParams | None = None,
           n_folds: int = 10, groups: str = "episode", mask_threshold: float = 10.0,
           seed: int = 0, progress: Callable[[CvResult, int, int], None] | None = None,
           select: str = "accuracy", motion: MotionParams | None = None,
           use_layout: bool = True) -> tuple[SearchResult, np.ndarray]:
    """Cross-validate every grid point; returns the results and the channel mask used.

    Each point is evaluated both by whole touch and over frames (``CvResult.evaluation``);
    ``groups`` picks which of the two ``mean``/``std`` report. ``select="touch"`` (needs
    ``groups="episode"``) picks the best point by touch accuracy, ``"balanced"`` by the
    balanced accuracy by whole touch. Motion features are used when the recording has the
    skin's layout (and ``use_layout``)."""
    if groups not in ("frame", "episode"):
        raise ValueError(f"groups must be 'frame' or 'episode', got {groups!r}")
    if select not in ("accuracy", "touch", "balanced") or (select == "touch"
                                                            and groups != "episode"):
        raise ValueError("select must be 'accuracy', 'balanced', or 'touch' with "
                         "groups='episode'")
    grid = grid or SearchGrid()
    som = som or SomParams()
    raws, labels, ep = training_data(rec)
    mask = channel_mask(np.concatenate(raws), mask_threshold)
    if not mask.any():
        raise ValueError("no skin channel was ever activated in the recording")
    y = np.concatenate(labels)
    present = np.bincount(y, minlength=N_CLASSES)
    if (present[present > 0] < n_folds).any():
        raise ValueError(f"too few frames of some class for {n_folds}-fold CV: {present.tolist()}")
    layout = rec.layout if use_layout else None
    motion = motion or MotionParams()
    t0 = time.perf_counter()
    points = grid.points()
    out: list[CvResult] = []
    for k, fp in enumerate(points):
        F = np.concatenate(episode_features(raws, mask, fp, layout, motion))
        ev = evaluate_features(F, y, ep, som, n_folds, seed)
        if groups == "episode":
            r = CvResult(fp, ev.touch_fold_acc, ev.touch_fold_balanced, ev.touch_fold_examples,
                         ev)
        else:
            r = CvResult(fp, ev.frame_fold_acc, ev.frame_fold_balanced, None, ev)
        out.append(r)
        if progress is not None:
            progress(out[-1], k + 1, len(points))
    res = SearchResult(out, len(y), int(mask.sum()), len(raws), time.perf_counter() - t0,
                       n_folds, groups, select=select, motion=layout is not None)
    return res, mask


def fit_final(rec: Recording, features: FeatureParams, mask: np.ndarray,
              som: SomParams | None = None, bias: BiasParams | None = None,
              info: dict | None = None, motion: MotionParams | None = None,
              use_layout: bool = True) -> SkinClassifier:
    """Train the run-time classifier on every usable frame of the recording."""
    raws, labels, _ = training_data(rec)
    clf = train(raws, labels, features, som, bias, mask=mask,
                layout=rec.layout if use_layout else None, motion=motion)
    clf.info.update(info or {})
    return clf


def format_table(res: SearchResult, top: int = 10) -> str:
    """The best ``top`` grid points, plus the worst, as a text table (accuracy in %)."""
    rows = sorted(res.results, key=lambda r: (-res.score(r), -r.mean))
    lines = [f"{'h':>3} {'a_w':>7} {'a_v':>7}   acc % (mean +- std over {res.folds} folds)"
             "   balanced acc %   touch acc %"]
    for r in rows[:top]:
        p = r.params
        lines.append(f"{p.h:>3} {p.a_w:>7.4g} {p.a_v:>7.4g}   "
                     f"{100 * r.mean:6.2f} +- {100 * r.std:.2f}{'':>24}{100 * r.balanced:6.2f}"
                     f"{'':>11}{100 * r.touch:6.2f}")
    if len(rows) > top:
        w = rows[-1]
        lines.append(f"... worst: h={w.params.h} a_w={w.params.a_w:.4g} a_v={w.params.a_v:.4g} "
                     f"{100 * w.mean:.2f} +- {100 * w.std:.2f}")
    return "\n".join(lines)


def parse_floats(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(",") if x.strip())


def grid_from_args(h: str | None, a_w: str | None, a_v: str | None,
                   base: SearchGrid = SearchGrid()) -> SearchGrid:
    """A grid from comma-separated lists (None keeps ``base``'s values)."""
    return SearchGrid(
        h=tuple(int(x) for x in parse_floats(h)) if h else base.h,
        a_w=parse_floats(a_w) if a_w else base.a_w,
        a_v=parse_floats(a_v) if a_v else base.a_v,
    )


def summary_lines(res: SearchResult) -> Sequence[str]:
    b = res.best
    w = min(res.results, key=lambda r: r.mean)
    hi = max(res.results, key=lambda r: r.mean)
    unit = "whole-touch" if res.groups == "episode" else "frame"
    lines = [
        f"{res.n_frames} frames, {res.n_episodes} examples, {res.n_channels} channels kept"
        + (", motion features on (skin layout in the recording)" if res.motion
           else ", no skin layout in the recording: 003's features only"),
        f"{len(res.results)} grid points x {res.folds}-fold CV ({unit} folds headline, the "
        f"other beside) in {res.seconds:.1f} s",
        f"accuracy ({unit} folds) ranges from {100 * w.mean:.1f} +- {100 * w.std:.1f} % "
        f"to {100 * hi.mean:.1f} +- {100 * hi.std:.1f} % (paper, frame folds: 80.2 +- 0.2 to "
        f"95.6 +- 0.7 %)",
        f"best ({res.select}): h={b.params.h} a_w={b.params.a_w:g} a_v={b.params.a_v:g} "
        f"(balanced accuracy there {100 * b.balanced:.1f} %"
        + (f", touch accuracy {100 * b.touch:.1f} %)" if b.fold_touch is not None else ")"),
    ]
    if b.evaluation is not None:
        lines += [f"at the best point, {line}" for line in b.evaluation.lines()]
    return lines


def sim_calibrated_model(path: str, *, examples: int = 12, seed: int = 0,
                         features: FeatureParams | None = None,
                         bias: BiasParams | None = None) -> SkinClassifier:
    """Demo helper: a scripted labelling session on ``sim.skin`` seed ``seed`` (written to
    ``path``), then the final classifier at ``features`` (default h=5, a_w=0, a_v=1, the best of
    the full grid on sim data) with the motion features (the session records the layout),
    without the search. Use it with a SimSkin of the same seed."""
    from tpc_hw.calibration.label_tool import run_scripted
    from tpc_hw.tactile.dataset import load_recording

    run_scripted(path, examples=examples, seed=seed)
    rec = load_recording(path)
    raws, labels, _ = training_data(rec)
    return train(raws, labels, features or FeatureParams(5, 0.0, 1.0), SomParams(),
                 bias or BiasParams(), layout=rec.layout)
