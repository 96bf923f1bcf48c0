"""Dataset D: resampling, hemisphere, labels, selection, storage."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tpc_hw.policy.dataset import Dataset, Source, resample_trajectory
from tpc_hw.policy.errors import PolicyError
from tpc_hw.store import StoreError

from .conftest import make_demos


def test_demonstrations_are_resampled_to_equal_length_from_tau_zero():
    demos = [make_demos(1, n, seed=s, duration_s=d)[0]
             for n, s, d in ((150, 0, 2.0), (260, 1, 3.0))]
    demos[1][:, 0] += 5.0            # a recording that did not start at 0 s
    src = Source("ann", "teleoperation", "ball")
    ds = Dataset.from_demonstrations(demos, n_points=50, source=src)
    assert len(ds) == 100 and ds.n_executions == 2
    for e, dur in ((0, 2.0), (1, 3.0)):
        rows = ds.points[ds.execution == e]
        assert rows[0, 0] == 0.0 and rows[-1, 0] == pytest.approx(dur)
        np.testing.assert_allclose(np.diff(rows[:, 0]), dur / 49)
        np.testing.assert_array_equal(ds.tau_index[ds.execution == e], np.arange(50))
    assert set(ds.sources) == {Source("ann", "teleoperation", "ball")}
    np.testing.assert_allclose(np.linalg.norm(ds.points[:, 4:], axis=1), 1.0)


def test_resampling_interpolates_position_linearly_and_orientation_by_slerp():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = Rotation.from_rotvec([0, 0, 1.0]).as_quat(scalar_first=True)
    rows = np.array([[0.0, 0, 0, 0, *q0], [1.0, 1.0, 2.0, -1.0, *q1]])
    out = resample_trajectory(rows, 3)
    np.testing.assert_allclose(out[1, 1:4], [0.5, 1.0, -0.5])
    mid = Rotation.from_quat(out[1, 4:], scalar_first=True).as_rotvec()
    np.testing.assert_allclose(mid, [0, 0, 0.5], atol=1e-12)


def test_quaternions_are_put_in_one_hemisphere():
    demos = make_demos(3, 80)
    demos[1] = demos[1].copy()
    demos[1][::3, 4:] *= -1.0           # same rotations, other sign on every third row
    ds = Dataset.from_demonstrations(demos, n_points=40)
    q = ds.points[:, 4:]
    ref = q.mean(axis=0)
    assert np.all(q @ ref > 0)
    # sign flips in the input change nothing once aligned
    clean = Dataset.from_demonstrations(make_demos(3, 80), n_points=40)
    np.testing.assert_allclose(ds.points, clean.points, atol=1e-12)


def test_add_execution_and_append_keep_ids_weights_and_labels(dataset):
    ex = make_demos(1, 120, seed=9)[0]
    ex[:, 4:] *= -1.0
    grown = dataset.add_execution(ex, source="touchpad_correction", weights=0.7)
    assert len(grown) == len(dataset) + dataset.n_points
    new = grown.execution == grown.execution.max()
    assert grown.execution.max() == dataset.execution.max() + 1
    assert np.all(grown.weights[new] == 0.7) and grown.is_correction[new].all()
    assert not grown.is_correction[~new].any()
    assert np.all(grown.points[new, 4:] @ dataset.points[:, 4:].mean(0) > 0)
    both = dataset.append(dataset)
    assert both.n_executions == 2 * dataset.n_executions
    # the original is untouched (immutable)
    assert len(dataset) == dataset.n_points * 5
    with pytest.raises(ValueError):
        dataset.points[0, 0] = 1.0


def test_at_tau_index_selects_one_row_per_execution(dataset):
    rows = dataset.at_tau_index(17)
    assert len(rows) == dataset.n_executions
    assert np.all(dataset.tau_index[rows] == 17)
    assert len(np.unique(dataset.execution[rows])) == len(rows)
    with pytest.raises(PolicyError):
        dataset.at_tau_index(dataset.n_points)


def test_save_load_round_trip(tmp_path, dataset):
    ds = dataset.add_execution(make_demos(1, 90, seed=3)[0],
                               source=Source("bob", "skin_correction", "cylinder"), weights=0.3)
    path = tmp_path / "d" / "demo.npz"
    ds.save(path)
    back = Dataset.load(path)
    np.testing.assert_array_equal(back.points, ds.points)
    np.testing.assert_array_equal(back.weights, ds.weights)
    np.testing.assert_array_equal(back.tau_index, ds.tau_index)
    np.testing.assert_array_equal(back.execution, ds.execution)
    assert back.sources == ds.sources
    assert (back.n_points, back.frame, back.arm) == (ds.n_points, ds.frame, ds.arm)
    assert [p.name for p in path.parent.iterdir()] == ["demo.npz"]   # no temp file left
    with np.load(path, allow_pickle=False) as z:                       # readable without pickle
        assert "points" in z.files


def test_load_rejects_other_files(tmp_path):
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not an npz")
    with pytest.raises(StoreError):
        Dataset.load(bad)
    with pytest.raises(StoreError):
        Dataset.load(tmp_path / "missing.npz")


@pytest.mark.parametrize("mutate, msg", [
    (lambda d: d.__setitem__((3, 2), np.nan), "NaN"),
    (lambda d: d.__setitem__((slice(None), 0), 0.0), "increasing"),
    (lambda d: d.__setitem__((5, slice(4, 8)), 0.0), "zero quaternion"),
])
def test_bad_executions_are_rejected(mutate, msg):
    demo = make_demos(1, 30)[0].copy()
    mutate(demo)
    with pytest.raises(PolicyError, match=msg):
        Dataset.from_demonstrations([demo], n_points=20)


def test_bad_shapes_and_weights_are_rejected(dataset):
    with pytest.raises(PolicyError, match=r"\(T, 8\)"):
        Dataset.from_demonstrations([np.zeros((10, 7))])
    with pytest.raises(PolicyError, match="weights"):
        dataset.with_weights(-np.ones(len(dataset)))
    with pytest.raises(PolicyError, match="technique"):
        Source(technique="telepathy")


def test_load_checks_format_and_version(tmp_path, dataset):
    from tpc_hw.policy.tpc import Policy
    from tpc_hw.store import save_arrays

    path = tmp_path / "d.npz"
    dataset.save(path)
    with pytest.raises(StoreError, match="tpc-policy"):
        Policy.load(path)                       # a dataset is not a policy
    future = tmp_path / "future.npz"
    save_arrays(future, "tpc-dataset", 99, {"points": dataset.points})
    with pytest.raises(StoreError, match="version 99"):
        Dataset.load(future)


def test_rows_can_be_selected_by_source(dataset):
    ds = dataset.add_execution(make_demos(1, 90, seed=5)[0],
                               source=Source("bob", "skin_correction", "ball"))
    bob = ds.source_mask(teacher="bob")
    assert bob.sum() == ds.n_points and np.all(ds.execution[bob] == ds.execution.max())
    assert not ds.source_mask(teacher="bob", technique="teleoperation").any()
    assert ds.source_mask().all()
    down = ds.with_weights(np.where(bob, 0.5, 1.0))
    assert down.weights[bob].tolist() == [0.5] * ds.n_points
