"""Description 1 (003): drift adjustment and blending, streaming == batch."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.tactile.features import FeatureParams, FeatureState, causal_min, compute_features


def test_causal_min_is_the_min_over_the_last_h_plus_one_frames():
    v = np.random.default_rng(0).uniform(0, 50, (120, 5))
    for h in (0, 1, 4, 15):
        ref = np.array([v[max(0, t - h): t + 1].min(0) for t in range(len(v))])
        np.testing.assert_array_equal(causal_min(v, h), ref)


@pytest.mark.parametrize("p", [FeatureParams(5, 0.0, 1.0), FeatureParams(7, 0.3, 0.2),
                               FeatureParams(15, 1.0, 0.0001), FeatureParams(0, 0.5, 0.5)])
def test_streaming_equals_batch(p):
    v = np.random.default_rng(1).uniform(0, 80, (200, 9))
    st = FeatureState(9, p)
    stream = np.array([st.step(x) for x in v])
    np.testing.assert_allclose(stream, compute_features(v, p), atol=1e-9)


def test_without_drift_adjustment_and_memory_features_are_the_readings():
    v = np.random.default_rng(2).uniform(0, 80, (30, 4))
    np.testing.assert_allclose(compute_features(v, FeatureParams(5, 0.0, 1.0)), v)


def test_drift_adjustment_removes_a_slow_offset_but_keeps_a_touch():
    t = np.arange(400)
    drift = 0.05 * t  # slow rise of the untouched level (counts)
    v = np.stack([drift, drift], axis=1)
    v[300:310, 0] += 80.0  # a touch on channel 0
    f = compute_features(v, FeatureParams(h=10, a_w=0.2, a_v=1.0))
    assert abs(f[290, 1]) < 1.0 and abs(f[290, 0]) < 1.0  # drift gone (it was 14.5 counts)
    assert f[305, 0] > 60.0  # the touch survives
    raw = compute_features(v, FeatureParams(h=10, a_w=0.0, a_v=1.0))
    assert raw[290, 1] > 14.0


def test_blending_remembers_past_readings_geometrically():
    v = np.zeros((10, 1))
    v[2] = 100.0
    f = compute_features(v, FeatureParams(h=5, a_w=0.0, a_v=0.25))[:, 0]
    np.testing.assert_allclose(f[2:6], 100 * 0.25 * 0.75 ** np.arange(4))


@pytest.mark.parametrize("kw", [dict(h=-1), dict(h=2.5), dict(a_w=1.5), dict(a_v=0.0),
                                dict(a_v=1.2)])
def test_out_of_range_parameters_are_rejected(kw):
    with pytest.raises(ValueError):
        FeatureParams(**kw)
