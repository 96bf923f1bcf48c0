"""Description 2 (003): delayed execution and the trend bias."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.tactile.bias import BiasParams, PredictionBias


def test_labels_are_executed_ell_steps_late():
    b = PredictionBias(BiasParams(alpha=0.3, lam=1.0, ell=3))  # lam=1: never biased
    out = [b.push(x) for x in [0, 1, 2, 3, 4, 5]]
    assert out == [None, None, None, 0, 1, 2]


def test_an_isolated_wrong_prediction_inside_a_trend_is_replaced():
    seq = [2] * 10 + [5] + [2] * 10
    out = PredictionBias(BiasParams(alpha=0.3, lam=0.3, ell=3)).run(np.array(seq))
    assert (out == 2).all()
    unbiased = PredictionBias(BiasParams(alpha=0.3, lam=1.0, ell=3)).run(np.array(seq))
    assert unbiased[10] == 5


def test_without_a_strong_trend_predictions_pass_unchanged():
    seq = np.array([0, 1, 0, 1, 0, 1, 0, 1])
    out = PredictionBias(BiasParams(alpha=0.1, lam=0.5, ell=2)).run(seq)
    np.testing.assert_array_equal(out, seq)


def test_paper_update_grows_without_bound_ema_stays_in_unit_range():
    paper = PredictionBias(BiasParams(alpha=0.1, update="paper"))
    ema = PredictionBias(BiasParams(alpha=0.1, update="ema"))
    for _ in range(100):
        paper.push(8)
        ema.push(8)
    assert paper.w[8] == pytest.approx(1.0 + 100 * 0.1)
    assert 0.99 < ema.w[8] <= 1.0 and ema.w.max() <= 1.0


def test_ema_update_lets_a_new_touch_through_quickly_after_a_long_null():
    def delay(update: str, n_null: int) -> int:
        b = PredictionBias(BiasParams(alpha=0.3, lam=0.3, ell=2, update=update))
        out = b.run(np.array([8] * n_null + [0] * 20))
        return int(np.flatnonzero(out == 0)[0]) - n_null

    assert delay("ema", 60) == delay("ema", 600) == 0
    # the paper's unbounded weights: the longer the null, the longer a touch is hidden
    assert 0 < delay("paper", 60) < delay("paper", 600)


def test_bad_labels_and_parameters_are_rejected():
    with pytest.raises(ValueError):
        PredictionBias(BiasParams()).push(9)
    with pytest.raises(ValueError):
        BiasParams(lam=2.0)
    with pytest.raises(ValueError):
        BiasParams(update="other")  # type: ignore[arg-type]
