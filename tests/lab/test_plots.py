"""The report's trajectory figures show what a task is judged with and where the teacher
corrected: built from small synthetic paths (the demo is not run)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tpc_hw.sim_backends.lab import plots
from tpc_hw.sim_backends.lab.world import GraspRegion, _axes

T = 40
TAUS = np.linspace(0.0, 4.0, T)
GOAL = np.array([-0.30, 0.15, 0.08, 0.0, 1.0, 0.0, 0.0])
# a cylinder-like region: free along x (5 cm), tight across it (1 cm, 2 cm), 0.3 rad
REGION = GraspRegion((0.05, 0.01, 0.02), 0.3, _axes(np.array([1.0, 0.0, 0.0])))
CORRECTED_AT = (10, 11, 25)
SCENE = plots.Scene("cyl", REGION, GOAL)


def _path(end_offset: np.ndarray) -> np.ndarray:
    s = (TAUS / TAUS[-1])[:, None]
    start = GOAL + np.r_[0.1, -0.1, -0.1, 0.0, 0.0, 0.0, 0.0]
    p = start + (GOAL + end_offset - start) * s
    p[:, 3:] /= np.linalg.norm(p[:, 3:], axis=1, keepdims=True)
    return p


def _inputs() -> tuple[list, list, list]:
    mu = _path(np.r_[0.01, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0])
    sigma = np.tile(np.eye(7) * 1e-4, (T, 1, 1))
    demos = [np.column_stack([TAUS, _path(np.r_[0.0, 0.005 * k, 0.0, 0, 0, 0, 0])])
             for k in range(3)]
    corrected = np.zeros(T)
    corrected[list(CORRECTED_AT)] = 1.0
    execution = np.column_stack([TAUS, _path(np.r_[0.02, 0.03, 0.0, 0, 0, 0, 0]), corrected])
    return [("4d", TAUS, mu, sigma)], demos, [execution]


def _by_gid(artists: list, gid: str) -> list:
    return [a for a in artists if a.get_gid() == gid]


def test_trajectory_plot_shades_the_judged_region_and_marks_the_corrections(
    tmp_path: Path,
) -> None:
    curves, demos, execs = _inputs()
    fig = plots.trajectory_figure("(a) cyl", plots.Paths(curves, demos, execs), scene=SCENE)
    axes = fig.axes
    assert len(axes) == 4
    half = np.array(REGION.tol_xyz)  # root-aligned axes (x, -y, -z): the same half-widths
    ex = execs[0]
    idx = np.array(CORRECTED_AT)
    for i, ax in enumerate(axes):
        (band,) = _by_gid(ax.patches, plots.REGION_GID)
        ext = band.get_extents().transformed(ax.transData.inverted())
        lo, hi = (GOAL[i] - half[i], GOAL[i] + half[i]) if i < 3 else (0.0, REGION.tol_angle_rad)
        assert (ext.y0, ext.y1) == pytest.approx((lo, hi), abs=1e-6)
        (marks,) = _by_gid(ax.collections, plots.CORRECTION_GID)
        got = marks.get_offsets()
        want_y = ex[idx, 1 + i] if i < 3 else plots.angle_to(GOAL, ex[idx, 4:8])
        np.testing.assert_allclose(got[:, 0], TAUS[idx])
        np.testing.assert_allclose(got[:, 1], want_y)
        assert ax.get_xlabel() == "tau (s)"
        assert "(m" in ax.get_ylabel() if i < 3 else "(rad)" in ax.get_ylabel()
    legend = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"grasp region (judged at the end)", "touch correction", "demonstration",
            "4d: GMR mean ± 1 sigma", "execution"} <= legend
    assert "(a) cyl" in fig._suptitle.get_text() and "task cyl" in fig._suptitle.get_text()
    plots._pyplot().close(fig)


def test_a_successful_end_pose_lies_inside_every_band() -> None:
    """The bands are the region success is judged with: a pose the region contains is inside
    all of them, one just outside a tolerance is outside that band."""
    lo, hi = plots.region_extent(REGION, GOAL)
    inside = GOAL.copy()
    inside[:3] += np.r_[0.049, -0.0099, 0.0199]
    assert REGION.contains(GOAL, inside)
    assert np.all((lo <= inside[:3]) & (inside[:3] <= hi))
    outside = GOAL.copy()
    outside[1] += 0.0101
    assert not REGION.contains(GOAL, outside)
    assert not lo[1] <= outside[1] <= hi[1]


def test_region_box_of_a_turned_object_has_its_corners_on_the_tolerances() -> None:
    region = GraspRegion((0.05, 0.01, 0.02), 0.3, _axes(np.array([1.0, 1.0, 0.0])))
    corners = plots.region_corners(region, GOAL)
    err = (corners - GOAL[:3]) @ region.axes.T
    np.testing.assert_allclose(np.abs(err), np.tile(region.tol_xyz, (8, 1)), atol=1e-12)
    lo, hi = plots.region_extent(region, GOAL)
    np.testing.assert_allclose(lo, corners.min(0), atol=1e-12)
    np.testing.assert_allclose(hi, corners.max(0), atol=1e-12)


def test_3d_figure_draws_the_region_box_and_the_corrections_where_they_happened() -> None:
    curves, demos, execs = _inputs()
    fig = plots.hand_paths_figure("(a) cyl", plots.Paths(curves, demos, execs), scene=SCENE)
    (ax,) = fig.axes
    (box,) = _by_gid(ax.collections, plots.REGION_GID)
    # mplot3d keeps a collection's 3D vertices in ``_faces`` (F, V, 3) (no public getter)
    verts = np.asarray(box._faces).reshape(-1, 3)
    lo, hi = plots.region_extent(REGION, GOAL)
    np.testing.assert_allclose(verts.min(0), lo, atol=1e-9)
    np.testing.assert_allclose(verts.max(0), hi, atol=1e-9)
    (marks,) = _by_gid(ax.collections, plots.CORRECTION_GID)
    xs, ys, zs = marks._offsets3d
    idx = np.array(CORRECTED_AT)
    np.testing.assert_allclose(np.column_stack([xs, ys, zs]), execs[0][idx, 1:4])
    assert ax.get_xlabel().startswith("x (m") and ax.get_zlabel() == "z (m)"
    assert "task cyl" in fig._suptitle.get_text()
    legend = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"grasp region", "touch correction", "4d: GMR mean", "execution"} <= legend
    plots._pyplot().close(fig)


def test_plot_functions_write_pngs_and_paths_without_flags_get_no_markers(
    tmp_path: Path,
) -> None:
    curves, demos, execs = _inputs()
    paths = plots.Paths(curves, demos, execs)
    a = plots.plot_trajectories(tmp_path / "p" / "a.png", "t", paths, scene=SCENE)
    b = plots.plot_hand_paths_3d(tmp_path / "p" / "a_3d.png", "t", paths, scene=SCENE)
    for p in (a, b):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(x.name for x in (tmp_path / "p").iterdir()) == ["a.png", "a_3d.png"]
    unflagged = [e[:, :8] for e in execs]
    fig = plots.trajectory_figure("t", plots.Paths(curves, demos, unflagged),
                                  scene=plots.Scene("cyl"))
    assert len(fig.axes) == 3  # no goal: no orientation panel, no region
    for ax in fig.axes:
        assert not _by_gid(ax.collections, plots.CORRECTION_GID)
        assert not _by_gid(ax.patches, plots.REGION_GID)
    plots._pyplot().close(fig)


def test_a_path_of_the_wrong_shape_is_refused() -> None:
    curves, demos, _ = _inputs()
    with pytest.raises(ValueError, match=r"\(T, 8\)"):
        plots.trajectory_figure("t", plots.Paths(curves, demos, [np.zeros((5, 7))]),
                                scene=plots.Scene("x"))


def test_merged_records_keep_each_tasks_plot_from_the_first_seed() -> None:
    """(a) runs its tasks in separate units: the report gets a plot per task, the first seed's."""
    from tpc_hw.sim_backends.lab.experiments import Record

    def rec(name: str, seed: int) -> Record:
        r = Record()
        r.plots.append((name, f"seed {seed}", [], [], [], plots.PlotMeta(name[2:])))
        return r

    merged = Record()
    for r in (rec("a_ball", 0), rec("a_cylinder", 0), rec("a_ball", 1), rec("a_cylinder", 1)):
        merged.merge(r)
    assert [(p[0], p[1]) for p in merged.plots] == [("a_ball", "seed 0"), ("a_cylinder", "seed 0")]
