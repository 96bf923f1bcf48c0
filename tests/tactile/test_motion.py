"""Motion features over a touch's time course, and the sim teacher's slides they rest on."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.clock import SimClock
from tpc_hw.sim_backends.skin import SimSkin, SimSkinConfig
from tpc_hw.sim_backends.skin_teacher import BACK, DOWN, FORWARD, ROLL_IN, ROLL_OUT, SkinTeacher
from tpc_hw.tactile.bias import BiasParams
from tpc_hw.tactile.classifier import SkinClassifier, train
from tpc_hw.tactile.features import FeatureParams, activation
from tpc_hw.tactile.motion import MotionParams, MotionState, motion_features

P = MotionParams(gain_dir=1.0, gain_m=1.0)  # unit gains: features in m and unit directions


def _touch(cls: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Activations (T, 360) of one sim-teacher touch of ``cls`` at 10 Hz, and the layout."""
    clock = SimClock()
    skin = SimSkin(SimSkinConfig(rate_hz=10.0, n_dead_taxels=0), clock=clock, seed=seed).open()
    teacher = SkinTeacher(skin, seed=seed)
    frames = []
    for k in range(30):
        if k == 5:
            teacher.perform(cls)
        clock.advance_s(0.1)
        frames.append(skin.read().raw)
    return activation(np.array(frames)), skin.layout


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_and_back_slides_move_the_centroid_along_the_forearm(seed):
    for cls, sign in ((FORWARD, -1.0), (BACK, 1.0)):  # r_forearm: -x toward the wrist
        v, layout = _touch(cls, seed)
        M = motion_features(v, layout, P)
        on = np.flatnonzero(np.any(M != 0, axis=1))
        assert len(on) >= 3
        dx, ds = M[on[-1], 2], M[on[-1], 3]
        assert sign * dx > 0.01 and abs(ds) < 0.5 * abs(dx)  # a cm or more along, little round
        assert np.all(M[: on[0]] == 0) and np.all(M[on[-1] + 1:] == 0)  # zero without contact


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_roll_slides_turn_the_contact_round_the_arm_and_presses_stay(seed):
    arcs = {}
    for cls in (ROLL_OUT, ROLL_IN, DOWN):
        v, layout = _touch(cls, seed)
        M = motion_features(v, layout, P)
        on = np.flatnonzero(np.any(M != 0, axis=1))
        arcs[cls] = (M[on[-1], 3], M[on[-1], 2])
    assert arcs[ROLL_OUT][0] * arcs[ROLL_IN][0] < 0  # opposite ways round
    assert min(abs(arcs[ROLL_OUT][0]), abs(arcs[ROLL_IN][0])) > 0.02
    assert np.hypot(*arcs[DOWN]) < 0.015  # a press drifts a few mm at most


def test_a_slide_round_the_arm_keeps_its_arc_speed():
    # a finger slides on the skin: 6 cm/s round a 4 cm forearm for 1 s turns 1.5 rad, not the
    # atan(6/4) = 0.98 rad of a straight tangent line re-projected on the cylinder
    clock = SimClock()
    skin = SimSkin(SimSkinConfig(rate_hz=10.0), clock=clock, seed=0).open()
    p = skin.press((-0.04, 0.0, 0.04), 3.0, 0.01, 2.0, (0.0, 0.06, 0.0))
    c = p.center_at(p.t0_ns + 1_000_000_000)
    assert np.hypot(c[1], c[2]) == pytest.approx(0.04)
    assert np.arctan2(c[1], c[2]) == pytest.approx(1.5, abs=1e-9)
    assert c[0] == pytest.approx(-0.04)


def test_streaming_state_is_the_batch_features_and_rejects_bad_input():
    v, layout = _touch(FORWARD, 4)
    st = MotionState(layout)
    np.testing.assert_array_equal(np.array([st.step(x) for x in v]), motion_features(v, layout))
    with pytest.raises(ValueError):
        st.step(v[0][:10])
    with pytest.raises(ValueError):
        MotionState(layout[:, :2])
    with pytest.raises(ValueError):
        MotionParams(a_m=0.0)


def test_classifier_with_layout_saves_loads_and_runs_online(sim_session, tmp_path):
    _, _, rec = sim_session
    eps = rec.usable()
    clf = train([e.clean_raw() for e in eps], [e.labels() for e in eps],
                FeatureParams(5, 0.0, 1.0), bias=BiasParams(ell=2), layout=rec.layout)
    assert clf.n_features == clf.n_channels + 6
    clf.save(tmp_path / "m.npz")
    back = SkinClassifier.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(back.layout, clf.layout)
    assert back.motion == clf.motion
    e = eps[5]
    online = back.online()
    som = [online.step(r, v)[0] for r, v in zip(e.raw, e.valid, strict=True)]
    np.testing.assert_array_equal(som, clf.predict_recording(e.clean_raw()))
    with pytest.raises(ValueError):
        train([e.clean_raw()], [e.labels()], FeatureParams(), layout=rec.layout[:10])
