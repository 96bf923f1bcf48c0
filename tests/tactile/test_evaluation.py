"""Issue 13 item 6: the classifier's headline accuracy uses folds by whole touch, and with the
touch's motion features the slide classes are recognised on touches never seen in training."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.calibration.skin_model import training_data
from tpc_hw.tactile.classifier import CLASS_NAMES
from tpc_hw.tactile.evaluation import (
    SLIDE_CLASSES,
    evaluate_by_touch,
    frame_folds,
    plot_confusion,
    touch_folds,
)
from tpc_hw.tactile.features import FeatureParams

FEATURES = FeatureParams(5, 0.0, 1.0)


@pytest.fixture(scope="module")
def evaluations(sim_session):
    _, _, rec = sim_session
    raws, labels, _ = training_data(rec)
    assert rec.layout is not None and rec.layout.shape == (360, 3)
    return (evaluate_by_touch(raws, labels, FEATURES, layout=rec.layout),
            evaluate_by_touch(raws, labels, FEATURES))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(2, 30), min_size=12, max_size=40), st.integers(2, 6),
       st.integers(0, 1000))
def test_touch_folds_never_put_one_touch_in_training_and_test(lengths, n_folds, seed):
    groups = np.repeat(np.arange(len(lengths)), lengths)
    y = np.repeat(np.arange(len(lengths)) % 3, lengths)
    seen = np.zeros(len(y), dtype=int)
    for tr, te in touch_folds(y, groups, n_folds, seed):
        assert not set(groups[tr]) & set(groups[te])
        seen[te] += 1
    assert np.all(seen == 1)  # every frame is tested exactly once


def test_frame_folds_do_split_touches_which_is_why_they_flatter(sim_session):
    _, _, rec = sim_session
    _, labels, groups = training_data(rec)
    y = np.concatenate(labels)
    shared = [len(set(groups[tr]) & set(groups[te])) for tr, te in frame_folds(y, 10)]
    assert min(shared) > 0


def test_touch_fold_balanced_accuracy_is_at_least_80_percent_with_motion_features(evaluations):
    ev, _ = evaluations
    assert ev.n_folds == 10 and ev.n_touches == 96
    assert ev.touch_balanced >= 0.80, ev.lines()
    assert ev.slide_balanced >= 0.75, ev.lines()
    recall = np.diag(ev.confusion) / ev.confusion.sum(1)
    assert np.all(recall[list(SLIDE_CLASSES)] >= 0.5), recall
    assert ev.confusion.sum() == ev.n_frames  # every frame predicted once, by its held-out fold


def test_003_features_alone_miss_the_slides_on_new_touches(evaluations):
    ev, plain = evaluations
    # frame folds flatter 003's features; by whole touch the slides fall near chance
    assert plain.frame_balanced > plain.touch_balanced + 0.05
    assert plain.slide_balanced < 0.6 < ev.slide_balanced
    assert ev.touch_balanced > plain.touch_balanced + 0.15
    text = "\n".join(ev.lines())
    assert "folds by whole touch" in text and "frame folds" in text


def test_confusion_plot_is_a_png(evaluations, tmp_path):
    ev, _ = evaluations
    path = plot_confusion(ev.confusion, CLASS_NAMES, tmp_path / "plots" / "skin_confusion.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    with pytest.raises(ValueError):
        plot_confusion(ev.confusion[:3], CLASS_NAMES, tmp_path / "bad.png")


def test_demo_skin_experiment_writes_the_confusion_png_and_both_accuracy_lines(evaluations,
                                                                                tmp_path):
    from tpc_hw.sim_backends.lab import skin_refinement as sr
    from tpc_hw.sim_backends.lab.experiments import Record

    ev, _ = evaluations
    rec = Record()
    rec.extra["classifier"] = ev
    (png,) = sr.skin_plots(tmp_path / "plots", rec)
    assert png == tmp_path / "plots" / "skin_confusion.png" and png.stat().st_size > 10_000
    table = sr.classifier_table(ev)
    assert [r[0].split(" (")[0] for r in table.rows] == ["by whole touch", "frames"]
    assert table.rows[0][2] == f"{100 * ev.touch_balanced:.1f}"
    assert sr.skin_plots(tmp_path, Record()) == []
