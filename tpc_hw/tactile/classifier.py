"""The ROBOSKIN touch classifier of seed 003: channel mask -> features -> SOM -> prediction bias.

Training (offline, :func:`train`): channels never activated during data gathering are masked out
(:func:`channel_mask`); features (Description 1) are computed per contiguous recording; a 2-D
batch SOM is trained on them and each node labelled with its majority class.

Run time (:class:`OnlineClassifier`, one skin frame at 10 Hz): mask -> streaming features -> the
winning node's label -> prediction bias (Description 2) -> the label to execute, ``ell`` frames
late. Labels: 0..7 the movement classes in :data:`CLASS_NAMES` order, 8 = null.

Saved as a versioned ``.npz`` (:mod:`tpc_hw.store`, no pickle): format ``tpc-hw.skin-classifier``.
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
from tpc_hw.tactile.som import BatchSOM, SomParams

CLASS_NAMES: tuple[str, ...] = (
    "forward", "back", "up", "down", "in", "out", "roll_out", "roll_in", "null",
)
"""Movement classes of 003 §3.1 plus null, in label order (agreed with tpc_hw.control.mapping)."""
NULL = 8
FORMAT = "tpc-hw.skin-classifier"
VERSION = 1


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


def episode_features(raws: Sequence[np.ndarray], mask: np.ndarray,
                     params: FeatureParams) -> list[np.ndarray]:
    """Features of each contiguous recording (state reset at each one), masked channels only."""
    return [_features(activation(np.asarray(r)[:, mask]), params) for r in raws]


@dataclass
class SkinClassifier:
    """A trained classifier. ``mask``: bool (n_taxels,), channels kept; ``som``: labelled map."""

    mask: np.ndarray
    features: FeatureParams
    som: BatchSOM
    bias: BiasParams = field(default_factory=BiasParams)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n_taxels(self) -> int:
        return int(len(self.mask))

    @property
    def n_channels(self) -> int:
        return int(self.mask.sum())

    def predict_recording(self, raw: np.ndarray) -> np.ndarray:
        """SOM labels (no bias) of one contiguous (T, n_taxels) uint8 recording."""
        F = episode_features([raw], self.mask, self.features)[0]
        return self.som.predict(F)

    def online(self) -> OnlineClassifier:
        """A fresh streaming classifier (features and bias state at their initial values)."""
        return OnlineClassifier(self)

    # -- persistence -------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        meta = {
            "features": dataclasses.asdict(self.features),
            "som": dataclasses.asdict(self.som.params),
            "bias": dataclasses.asdict(self.bias),
            "classes": list(CLASS_NAMES),
            "info": self.info,
        }
        save_arrays(path, FORMAT, VERSION, {
            "mask": self.mask.astype(bool),
            "weights": self.som.weights,
            "node_labels": self.som.node_labels,
        }, meta)

    @classmethod
    def load(cls, path: str | Path) -> SkinClassifier:
        meta, arr = load_arrays(path, FORMAT, VERSION)
        try:
            if list(meta["classes"]) != list(CLASS_NAMES):
                raise StoreError(f"{path}: class list {meta['classes']} differs from {CLASS_NAMES}")
            som = BatchSOM(SomParams(**meta["som"]), arr["weights"], arr["node_labels"])
            clf = cls(np.asarray(arr["mask"], dtype=bool), FeatureParams(**meta["features"]), som,
                      BiasParams(**meta["bias"]), dict(meta.get("info", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise StoreError(f"{path}: malformed skin classifier ({exc})") from exc
        if som.weights.shape != (som.n_nodes, clf.n_channels):
            raise StoreError(f"{path}: SOM weights {som.weights.shape} do not match "
                             f"{som.n_nodes} nodes x {clf.n_channels} channels")
        return clf


class OnlineClassifier:
    """Per-frame classification at run time: :meth:`step` returns (SOM label, executed label)."""

    def __init__(self, clf: SkinClassifier) -> None:
        self.clf = clf
        self._idx = np.flatnonzero(clf.mask)
        self._feat = FeatureState(len(self._idx), clf.features)
        self._bias = PredictionBias(clf.bias, N_CLASSES)
        self.n_frames = 0

    def reset(self) -> None:
        self._feat.reset()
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
        f = self._feat.step(RAW_NO_TOUCH - r)
        som = self.clf.som
        label = int(som.node_labels[som.winner(f)])
        self.n_frames += 1
        return label, self._bias.push(label)


def train(raws: Sequence[np.ndarray], labels: Sequence[np.ndarray], features: FeatureParams,
          som: SomParams | None = None, bias: BiasParams | None = None,
          mask: np.ndarray | None = None, mask_threshold: float = 10.0) -> SkinClassifier:
    """Train on contiguous recordings ``raws[k]`` (T_k, n_taxels) uint8 with ``labels[k]`` (T_k,).

    ``mask``: channels to keep (default: :func:`channel_mask` of all frames).
    """
    if not raws:
        raise ValueError("no recordings to train on")
    if mask is None:
        mask = channel_mask(np.concatenate(raws), mask_threshold)
    if not mask.any():
        raise ValueError("no skin channel was ever activated: nothing to learn from")
    F = np.concatenate(episode_features(raws, mask, features))
    y = np.concatenate([np.asarray(lab, dtype=np.int64) for lab in labels])
    m = BatchSOM(som or SomParams()).fit(F)
    m.label_nodes(F, y, N_CLASSES)
    return SkinClassifier(np.asarray(mask, dtype=bool), features, m, bias or BiasParams())
