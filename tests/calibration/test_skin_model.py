"""Acceptance (issue 8): on sim skin data from a scripted labelling session, 10-fold accuracy
>= 90 % at the best parameters; the accuracy depends on the feature parameters (003 §3.2).
Issue 13: the headline is by folds of whole touches, 003's frame folds are printed beside."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.calibration.label_tool import run_scripted
from tpc_hw.calibration.skin_model import SearchGrid, search
from tpc_hw.cli import main
from tpc_hw.tactile.classifier import SkinClassifier
from tpc_hw.tactile.dataset import load_recording


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("skin") / "session.jsonl"
    summary = run_scripted(str(path), examples=8, seed=5)
    assert sum(summary.accepted.values()) == 64
    return path


def test_ten_fold_accuracy_at_the_best_parameters_is_at_least_90_percent(session):
    rec = load_recording(session)
    grid = SearchGrid(h=(5,), a_w=(0.0,), a_v=(0.0001, 1.0))  # coarse: the CLI runs the full grid
    # 003's protocol: frame folds, 003's features only
    res, mask = search(rec, grid, n_folds=10, groups="frame", use_layout=False)
    assert res.folds == 10 and all(len(r.fold_acc) == 10 for r in res.results)
    assert res.best.mean >= 0.90, res.best
    assert res.best.mean - res.worst.mean > 0.1  # the feature parameters matter
    assert 0 < res.best.std < 0.05
    assert 100 < mask.sum() < 360  # never-activated channels masked


def test_cli_trains_and_saves_the_final_model(session, tmp_path, capsys):
    out = tmp_path / "skin_model.npz"
    rc = main(["calibrate", "skin-model", str(session), "--out", str(out), "--folds", "3",
               "--h", "5", "--a-w", "0", "--a-v", "1", "--map", "8", "--ell", "2"])
    text = capsys.readouterr().out
    assert rc == 0 and "accuracy (whole-touch folds) ranges from" in text
    assert "best (accuracy): h=5 a_w=0 a_v=1" in text
    assert "at the best point, folds by whole touch (3-fold" in text
    assert "at the best point, frame folds (003's protocol" in text
    assert "motion features on" in text
    clf = SkinClassifier.load(out)
    assert clf.layout is not None and clf.info["cv_groups"] == "episode"
    assert 0.0 < clf.info["cv_touch_balanced"] <= 1.0 and 0.0 < clf.info["cv_frame_acc"] <= 1.0
    assert clf.features.h == 5 and clf.bias.ell == 2 and clf.som.params.rows == 8
    assert 0.5 < clf.info["cv_mean"] <= 1.0
    e = load_recording(session).usable()[0]
    pred = clf.predict_recording(e.clean_raw())
    assert (pred == e.labels()).mean() > 0.7
    rc = main(["calibrate", "skin-model", str(session), "--out", str(tmp_path / "x.npz"),
               "--folds", "3", "--h", "5", "--a-w", "0", "--a-v", "0.0001", "--map", "6",
               "--min-accuracy", "0.99"])
    assert rc == 3


def test_cli_rejects_a_file_that_is_not_a_recording(tmp_path, capsys):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"hello": 1}\n')
    assert main(["calibrate", "skin-model", str(bad), "--out", str(tmp_path / "m.npz")]) == 2
    assert "not a tpc-hw.skin-recording" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()


def test_cli_explains_unusable_data(tmp_path, capsys):
    from tpc_hw.tactile.dataset import RecordingWriter

    p = tmp_path / "tiny.jsonl"
    with RecordingWriter(p, 360, ["x"]) as w:
        w.begin_episode(0, 0)
        w.frame(1, np.full(360, 240, np.uint8), False)
        w.end_episode("accepted", 2)
    assert main(["calibrate", "skin-model", str(p), "--out", str(tmp_path / "m.npz")]) == 1
    assert "no skin channel was ever activated" in capsys.readouterr().err
    assert main(["label", "--scripted", "--out", str(tmp_path / "r.jsonl"),
                 "--classes", "sideways"]) == 2
    assert "unknown class 'sideways'" in capsys.readouterr().err


def test_touch_accuracy_counts_examples_by_their_majority_label():
    from tpc_hw.calibration.skin_model import touch_accuracy

    y = np.array([8, 0, 0, 0, 8, 8, 3, 3, 8, 8, 5, 5])
    g = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2])
    pred = np.array([8, 0, 1, 0, 8, 8, 2, 2, 3, 8, 8, 8])  # ex0 right, ex1 wrong, ex2 silent
    assert touch_accuracy(pred, y, g) == pytest.approx(1 / 3)


def test_default_search_scores_by_whole_touch_with_frame_folds_beside(session):
    rec = load_recording(session)
    res, _ = search(rec, SearchGrid(h=(5,), a_w=(0.0,), a_v=(1.0,)), n_folds=5,
                    select="balanced")
    r = res.best
    assert res.groups == "episode" and res.motion
    np.testing.assert_array_equal(r.fold_acc, r.evaluation.touch_fold_acc)
    assert r.evaluation.touch_balanced >= 0.75 and r.evaluation.frame_acc > 0.9
    assert res.score(r) == r.evaluation.touch_balanced


def test_search_by_touch_accuracy_needs_whole_example_folds(session):
    rec = load_recording(session)
    grid = SearchGrid(h=(5,), a_w=(0.0,), a_v=(1.0,))
    res, _ = search(rec, grid, n_folds=4, groups="episode", select="touch")
    r = res.best
    assert r.fold_touch is not None and len(r.fold_touch) == 4 and 0.0 <= r.touch <= 1.0
    with pytest.raises(ValueError):
        search(rec, grid, n_folds=4, groups="frame", select="touch")
