"""The whole classifier on a scripted sim session: training, run time, save/load."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.store import StoreError
from tpc_hw.tactile.bias import BiasParams
from tpc_hw.tactile.classifier import NULL, SkinClassifier, class_index, train
from tpc_hw.tactile.features import FeatureParams
from tpc_hw.tactile.som import SomParams


@pytest.fixture(scope="module")
def trained(sim_session):
    _, _, rec = sim_session
    eps = rec.usable()
    clf = train([e.clean_raw() for e in eps], [e.labels() for e in eps],
                FeatureParams(5, 0.0, 1.0), SomParams(10, 10), BiasParams(ell=2))
    return clf, eps


def test_the_scripted_session_has_every_class_with_null_around_touches(sim_session):
    _, summary, rec = sim_session
    assert summary.accepted == {c: 12 for c in range(8)}
    for e in rec.usable():
        y = e.labels()
        assert y[0] == NULL and y[-1] == NULL and (y == e.cls).sum() >= 2


def test_unused_channels_are_masked(trained, sim_session):
    clf, eps = trained
    untouched = np.all(np.concatenate([e.clean_raw() for e in eps]) >= 235, axis=0)
    assert not clf.mask[untouched].any()  # channels never activated are dropped
    assert 100 < clf.n_channels < 360


def test_training_fit_is_well_above_chance(trained):
    clf, eps = trained
    pred = np.concatenate([clf.predict_recording(e.clean_raw()) for e in eps])
    y = np.concatenate([e.labels() for e in eps])
    assert (pred == y).mean() > 0.85


def test_online_classifier_matches_the_batch_path_frame_by_frame(trained):
    clf, eps = trained
    e = eps[3]
    online = clf.online()
    steps = [online.step(r, v) for r, v in zip(e.raw, e.valid, strict=True)]
    np.testing.assert_array_equal([s[0] for s in steps], clf.predict_recording(e.clean_raw()))
    executed = [s[1] for s in steps]
    assert executed[:2] == [None, None] and all(x is not None for x in executed[2:])


def test_save_load_round_trip_predicts_the_same(trained, tmp_path):
    clf, eps = trained
    clf.save(tmp_path / "m.npz")
    back = SkinClassifier.load(tmp_path / "m.npz")
    assert back.features == clf.features and back.bias == clf.bias
    for e in eps[:5]:
        np.testing.assert_array_equal(back.predict_recording(e.clean_raw()),
                                      clf.predict_recording(e.clean_raw()))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(StoreError):
        SkinClassifier.load(tmp_path / "bad.npz")


def test_class_names():
    assert class_index("roll-out") == 6 and class_index("NULL") == 8
    with pytest.raises(ValueError):
        class_index("sideways")
