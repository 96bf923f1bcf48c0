"""The ROBOSKIN touch classifier of seed 003: channel mask -> features -> SOM -> prediction bias.

Training (offline, :func:`train`): channels never activated during data gathering are masked out
(:func:`channel_mask`); features (Description 1) are computed per contiguous recording; a 2-D
batch SOM is trained on them and each node labelled with its majority class.

Run time (:class:`OnlineClassifier`, one skin frame at 10 Hz): mask -> streaming features -> the
winning node's label -> prediction bias (Description 2) -> the label to execute, ``ell`` frames
late. Labels: 0..7 the movement classes in :data:`CLASS_NAMES` order, 8 = null.

With the skin's ``layout`` (taxel positions, forearm frame), each frame's feature vector also
holds the touch's time course (:mod:`tpc_hw.tactile.motion`: where the contact is round the
arm and how far it has moved since it began, along and round the forearm axis): the extension
that makes the slide classes (forward, back, roll) recognisable on touches never seen in
training. Without a layout the features are 003's alone.

Saved as a versioned ``.npz`` (:mod:`tpc_hw.store`, no pickle): format ``tpc-hw.skin-classifier``
(version 2 adds the optional layout and motion parameters; version 1 files still load).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tpc_hw.store import StoreError, load_arrays, save_arrays
from tpc_hw.tactile.bias import N_CLASSES, BiasParams, PredictionBias
from tpc_hw.tactile.features import RAW_NO_TOUCH, FeatureParams, FeatureState, activation
from tpc_hw.tactile.features import compute_features as _features
from tpc_hw.tactile.motion import N_MOTION, MotionParams, MotionState, motion_features
from tpc_hw.tactile.som import BatchSOM, SomParams

CLASS_NAMES: tuple[str, ...] = (
    "forward", "back", "up", "down", "in", "out", "roll_out", "roll_in", "null",
)
"""Movement classes of 003 §3.1 plus null, in label order (agreed with tpc_hw.control.mapping)."""
NULL = 8
FORMAT = "tpc-hw.skin-classifier"
VERSION = 2


def class_index(name: str) -> int:
    """Label of a class name (``"roll-out"`` and ``"roll_out"`` both accepted)."""
    key = name.strip().lower().replace("-", "_").replace(" ", "_")
    if key not in CLASS_NAMES:
        raise ValueError(f"unknown class {name!r}; expected one of {', '.join(CLASS_NAMES)}")
    return CLASS_NAMES.index(key)


def channel_mask(raw: np.ndarray, threshold: float = 10.0) -> np.ndarray:
    """Channels activated at some time: (max activation - median activation) > ``threshold``.

    ``raw``: (T, n_taxels) uint8 frames of the whole data gathering. Returns bool (n_taxels,).
    """
    v = activation(raw)
    if v.ndim != 2 or len(v) == 0:
        raise ValueError(f"expected (T, n_taxels) raw frames, got shape {np.shape(raw)}")
    return (v.max(0) - np.median(v, axis=0)) > threshold


def episode_features(raws: Sequence[np.ndarray], mask: np.ndarray, params: FeatureParams,
                     layout: np.ndarray | None = None,
                     motion: MotionParams | None = None) -> list[np.ndarray]:
    """Features of each contiguous recording (state reset at each one), masked channels only.

    With ``layout`` ((n_taxels, 3) m), the motion features of the touch (``motion``, default
    :class:`MotionParams`) follow the per-channel ones in each row."""
    out = []
    for r in raws:
        v = activation(np.asarray(r)[:, mask])
        F = _features(v, params)
        if layout is not None:
            M = motion_features(v, np.asarray(layout)[mask], motion or MotionParams())
            F = np.hstack([F, M])
        out.append(F)
    return out


@dataclass
class SkinClassifier:
    """A trained classifier. ``mask``: bool (n_taxels,), channels kept; ``som``: labelled map."""

    mask: np.ndarray
    features: FeatureParams
    som: BatchSOM
    bias: BiasParams = field(default_factory=BiasParams)
    info: dict[str, Any] = field(default_factory=dict)
    layout: np.ndarray | None = None
    """(n_taxels, 3) taxel positions (m, forearm frame): motion features on; None: 003 only."""
    motion: MotionParams = field(default_factory=MotionParams)

    @property
    def n_taxels(self) -> int:
        return int(len(self.mask))

    @property
    def n_channels(self) -> int:
        return int(self.mask.sum())

    @property
    def n_features(self) -> int:
        """Length of a feature row: kept channels, plus the motion features with a layout."""
        return self.n_channels + (0 if self.layout is None else N_MOTION)

    def predict_recording(self, raw: np.ndarray) -> np.ndarray:
        """SOM labels (no bias) of one contiguous (T, n_taxels) uint8 recording."""
        return self.som.predict(self.recording_features(raw))

    def recording_features(self, raw: np.ndarray) -> np.ndarray:
        """Feature rows of one contiguous (T, n_taxels) uint8 recording."""
        return episode_features([raw], self.mask, self.features, self.layout, self.motion)[0]

    def online(self) -> OnlineClassifier:
        """A fresh streaming classifier (features and bias state at their initial values)."""
        return OnlineClassifier(self)

    # -- persistence -------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        meta = {
            "features": dataclasses.asdict(self.features),
            "som": dataclasses.asdict(self.som.params),
            "bias": dataclasses.asdict(self.bias),
            "motion": None if self.layout is None else dataclasses.asdict(self.motion),
            "classes": list(CLASS_NAMES),
            "info": self.info,
        }
        arrays = {
            "mask": self.mask.astype(bool),
            "weights": self.som.weights,
            "node_labels": self.som.node_labels,
        }
        if self.layout is not None:
            arrays["layout"] = np.asarray(self.layout, dtype=np.float64)
        save_arrays(path, FORMAT, VERSION, arrays, meta)

    @classmethod
    def load(cls, path: str | Path) -> SkinClassifier:
        meta, arr = load_arrays(path, FORMAT, VERSION)
        try:
            if list(meta["classes"]) != list(CLASS_NAMES):
                raise StoreError(f"{path}: class list {meta['classes']} differs from {CLASS_NAMES}")
            som = BatchSOM(SomParams(**meta["som"]), arr["weights"], arr["node_labels"])
            layout = arr.get("layout")
            motion = meta.get("motion")
            if (layout is None) != (motion is None):
                raise ValueError("layout and motion parameters must come together")
            clf = cls(np.asarray(arr["mask"], dtype=bool), FeatureParams(**meta["features"]), som,
                      BiasParams(**meta["bias"]), dict(meta.get("info", {})), layout,
                      MotionParams(**motion) if motion is not None else MotionParams())
        except (KeyError, TypeError, ValueError) as exc:
            raise StoreError(f"{path}: malformed skin classifier ({exc})") from exc
        if clf.layout is not None and clf.layout.shape != (clf.n_taxels, 3):
            raise StoreError(f"{path}: layout {clf.layout.shape} does not match "
                             f"{clf.n_taxels} taxels")
        if som.weights.shape != (som.n_nodes, clf.n_features):
            raise StoreError(f"{path}: SOM weights {som.weights.shape} do not match "
                             f"{som.n_nodes} nodes x {clf.n_features} features")
        return clf


class OnlineClassifier:
    """Per-frame classification at run time: :meth:`step` returns (SOM label, executed label)."""

    def __init__(self, clf: SkinClassifier) -> None:
        self.clf = clf
        self._idx = np.flatnonzero(clf.mask)
        self._feat = FeatureState(len(self._idx), clf.features)
        self._motion = (None if clf.layout is None
                        else MotionState(np.asarray(clf.layout)[self._idx], clf.motion))
        self._bias = PredictionBias(clf.bias, N_CLASSES)
        self.n_frames = 0

    def reset(self) -> None:
        self._feat.reset()
        if self._motion is not None:
            self._motion.reset()
        self._bias.reset()
        self.n_frames = 0

    def step(self, raw: np.ndarray, valid: np.ndarray | None = None) -> tuple[int, int | None]:
        """Classify one (n_taxels,) uint8 frame. Channels flagged not ``valid`` read as untouched.

        Returns ``(som_label, executed)``: ``executed`` is the label to act on now (the biased
        prediction of ``ell`` frames ago), None during the first ``ell`` frames.
        """
        raw = np.asarray(raw)
        if raw.shape != (self.clf.n_taxels,):
            raise ValueError(f"expected ({self.clf.n_taxels},) raw frame, got shape {raw.shape}")
        r = raw[self._idx].astype(np.float64)
        if valid is not None:
            r = np.where(np.asarray(valid)[self._idx], r, RAW_NO_TOUCH)
        v = RAW_NO_TOUCH - r
        f = self._feat.step(v)
        if self._motion is not None:
            f = np.concatenate([f, self._motion.step(v)])
        som = self.clf.som
        label = int(som.node_labels[som.winner(f)])
        self.n_frames += 1
        return label, self._bias.push(label)


def train(raws: Sequence[np.ndarray], labels: Sequence[np.ndarray], features: FeatureParams,
          som: SomParams | None = None, bias: BiasParams | None = None,
          mask: np.ndarray | None = None, mask_threshold: float = 10.0,
          layout: np.ndarray | None = None,
          motion: MotionParams | None = None) -> SkinClassifier:
    """Train on contiguous recordings ``raws[k]`` (T_k, n_taxels) uint8 with ``labels[k]`` (T_k,).

    ``mask``: channels to keep (default: :func:`channel_mask` of all frames). ``layout``:
    (n_taxels, 3) taxel positions (m), to add the touch's motion features (``motion``).
    """
    if not raws:
        raise ValueError("no recordings to train on")
    if mask is None:
        mask = channel_mask(np.concatenate(raws), mask_threshold)
    if not mask.any():
        raise ValueError("no skin channel was ever activated: nothing to learn from")
    if layout is not None:
        layout = np.asarray(layout, dtype=np.float64)
        if layout.shape != (len(mask), 3):
            raise ValueError(f"layout must be ({len(mask)}, 3) taxel positions, "
                             f"got shape {layout.shape}")
    motion = motion or MotionParams()
    F = np.concatenate(episode_features(raws, mask, features, layout, motion))
    y = np.concatenate([np.asarray(lab, dtype=np.int64) for lab in labels])
    m = BatchSOM(som or SomParams()).fit(F)
    m.label_nodes(F, y, N_CLASSES)
    return SkinClassifier(np.asarray(mask, dtype=bool), features, m, bias or BiasParams(),
                          layout=layout, motion=motion)
