"""``tpc-hw calibrate skin-baseline | touchpads | xsens`` on the default sim rig."""

from __future__ import annotations

import numpy as np

from tpc_hw.calibration.skin_baseline import SkinBaseline, measure
from tpc_hw.cli import main
from tpc_hw.store import load_arrays


def test_skin_baseline_finds_the_stuck_taxels():
    from tpc_hw.clock import SimClock
    from tpc_hw.sim_backends.skin import SimSkin, SimSkinConfig

    skin = SimSkin(SimSkinConfig(n_dead_taxels=7), clock=SimClock(), seed=3).open()
    b = measure(skin, 1.0)
    np.testing.assert_array_equal(b.stuck, skin.dead)
    healthy = ~(b.stuck | b.invalid)
    assert abs(np.median(b.mean_raw[healthy]) - 240) < 3
    assert 0.2 < np.median(b.std_raw[healthy]) < 2.0


def test_skin_baseline_cli_saves_a_versioned_file(tmp_path, capsys):
    out = tmp_path / "b.npz"
    assert main(["calibrate", "skin-baseline", "--out", str(out), "--duration", "1"]) == 0
    b = SkinBaseline.load(out)
    assert b.mean_raw.shape == (360,) and b.n_frames >= 10
    assert "stuck" in capsys.readouterr().out


def test_touchpad_gains_from_guided_swipes(capsys):
    assert main(["calibrate", "touchpads", "--swipes", "2", "--full-m", "0.02"]) == 0
    text = capsys.readouterr().out
    k_v = float(text.split("k_v = ")[-1].split()[0])
    k_w = float(text.split("k_w = ")[-1].split()[0])
    # sim teacher swipes ~400 px: a full swipe should ask for ~2 cm and ~0.2 rad
    assert 0.02 / 600 < k_v < 0.02 / 250 and abs(k_w / k_v - 10.0) < 1e-6


def test_xsens_npose_alignment_makes_the_npose_angles_zero(tmp_path, capsys):
    out = tmp_path / "x.npz"
    assert main(["calibrate", "xsens", "--out", str(out), "--duration", "0.5"]) == 0
    meta, a = load_arrays(out, "tpc-hw.xsens-npose", 1)
    assert a["sensor_to_segment_wxyz"].shape == (3, 4)
    np.testing.assert_allclose(np.linalg.norm(a["sensor_to_segment_wxyz"], axis=1), 1.0)
    assert np.abs(a["residual_rad"]).max() < np.radians(1.0)
    assert meta["n_frames"] >= 3
