"""The demo report's figures (PNG, matplotlib's Agg backend: no screen needed).

- :func:`plot_trajectories`: hand position (x, y, z) and orientation error over tau, like the
  papers' figures: demonstrations, the policies' GMR mean with its 1-sigma envelope, executions;
  the task's grasp region as a shaded band and every touch correction as a marker.
- :func:`plot_hand_paths_3d`: the same hand paths in 3D (mplot3d) with the grasp region as a box.
- :func:`plot_bars`: grouped success bars.

Frames and units: positions are the hand frame's origin in the robot root frame (``root_link``,
m); orientation error is the rotation angle (rad) from the task's goal orientation, the quantity
:meth:`tpc_hw.sim_backends.lab.world.GraspRegion.contains` compares with ``tol_angle_rad``.

The region drawn is the one success is judged with (:class:`~.world.GraspRegion`): a box of
half-widths ``tol_xyz`` along the object's axes around the goal, plus the angle tolerance. The
band of a root axis is the box's extent along that axis (for every task of :data:`~.world.TASKS`
the object axes are root-aligned, so the bands are the region itself). A task is judged on where
a motion ends (the final pose, tau = the policy's duration), so the bands mark that target, not a
constraint on the path before it.

Artists carry a ``gid`` (:data:`REGION_GID`, :data:`CORRECTION_GID`) so that a test, or a
reader of the SVG, can find them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tpc_hw.sim_backends.lab.world import TASKS, GraspRegion

REGION_GID = "grasp_region"
CORRECTION_GID = "touch_corrections"

Curve = tuple[str, np.ndarray, np.ndarray, np.ndarray]
"""``(label, taus (T,) s, mu (T, 7), Sigma (T, 7, 7))``: a policy's GMR prediction."""

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")
DEMO_COLOR = "0.55"
EXEC_COLOR = "tab:red"
REGION_COLOR = "tab:green"


@dataclass(frozen=True)
class PlotMeta:
    """What an experiment's plot entry is about, beside its data (``Record.plots``)."""

    task: str
    """the task (:data:`~.world.TASKS` key) whose grasp region the plot shows"""
    demo_label: str = "demonstration"
    """legend name of the thin grey paths"""
    exec_label: str = "execution"
    """legend name of the dashed red paths"""
    with_3d: bool = False
    """also write the 3D hand-path figure"""


class Paths(NamedTuple):
    """What a figure draws: the policies' GMR predictions (:data:`Curve`), the demonstrations
    and the executions, (T, 8) rows ``[tau, pose]`` or (T, 9) with a last column ``corrected``
    (1 where a touch correction arrived at that tau)."""

    curves: Sequence[Curve]
    demos: Sequence[np.ndarray] = ()
    executions: Sequence[np.ndarray] = ()


@dataclass(frozen=True)
class Scene:
    """What a figure draws its paths against: the task's name, the grasp region and goal (7,)
    it is judged with (the region bands and the orientation panel need both), and the legend
    names of the thin grey paths (demonstrations) and of the dashed red ones (executions)."""

    task_name: str
    region: GraspRegion | None = None
    goal: np.ndarray | None = None
    demo_label: str = "demonstration"
    exec_label: str = "execution"


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _place(fig: Any, *, bottom: float, bottom_in: float, left_in: float, right_in: float,
           top_in: float, wspace: float = 0.2) -> None:
    """Fixed margins (inches; ``bottom``: the fraction of the height kept for the legend below
    the axes, plus ``bottom_in``) instead of ``tight_layout``, which lays the figure out once
    more only to measure it (a third of a figure's cost). The margins are what tight_layout
    gave for these figures (tick labels of at most 5 characters, two-line titles)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left_in / w, right=1 - right_in / w, bottom=bottom + bottom_in / h,
                        top=1 - top_in / h, wspace=wspace)


def region_extent(region: GraspRegion, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The region's box extent along the root axes: ``(lo (3,), hi (3,))`` in m."""
    half = np.abs(np.asarray(region.axes)).T @ np.asarray(region.tol_xyz, dtype=float)
    g = np.asarray(goal[:3], dtype=float)
    return g - half, g + half


def region_corners(region: GraspRegion, goal: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of the region's box in the root frame (m), bit order (x, y, z)."""
    tol = np.asarray(region.tol_xyz, dtype=float)
    signs = np.array([[(k >> b) & 1 for b in range(3)] for k in range(8)], dtype=float) * 2 - 1
    return np.asarray(goal[:3], dtype=float) + (signs * tol) @ np.asarray(region.axes)


def angle_to(goal: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) from ``goal[3:]`` to each row of ``quats`` (N, 4) wxyz, the angle
    :func:`~.world.quat_angle` measures."""
    g = np.asarray(goal[3:7], dtype=float)
    g = g / np.linalg.norm(g)
    q = np.asarray(quats, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return 2.0 * np.arccos(np.clip(np.abs(q @ g), 0.0, 1.0))


def _split(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[tau, pose(7)]`` or ``[tau, pose(7), corrected]`` rows -> taus, poses, corrected mask."""
    rows = np.asarray(rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] not in (8, 9):
        raise ValueError(f"a path must be (T, 8) [tau, pose] or (T, 9) [.., corrected], got "
                         f"{rows.shape}")
    corrected = rows[:, 8] > 0.5 if rows.shape[1] == 9 else np.zeros(len(rows), dtype=bool)
    return rows[:, 0], rows[:, 1:8], corrected


def _region_note(region: GraspRegion) -> str:
    cm = ", ".join(f"{100 * t:.1f}" for t in region.tol_xyz)
    return (f"grasp region ±({cm}) cm on the object's axes, orientation within "
            f"{region.tol_angle_rad:.2f} rad")


def trajectory_figure(title: str, paths: Paths, *, scene: Scene) -> Any:
    """The figure of :func:`plot_trajectories` (a ``matplotlib.figure.Figure``, not saved)."""
    curves, demos, executions = paths
    task_name, region, goal = scene.task_name, scene.region, scene.goal
    demo_label, exec_label = scene.demo_label, scene.exec_label
    plt = _pyplot()
    n_panels = 4 if goal is not None else 3
    fig, axes = plt.subplots(1, n_panels, figsize=(4.0 * n_panels, 4.1), sharex=True)
    if region is not None and goal is not None:
        lo, hi = region_extent(region, goal)
    for i in range(n_panels):
        ax = axes[i]
        pos = i < 3

        def value(poses: np.ndarray, i: int = i, pos: bool = pos) -> np.ndarray:
            return poses[:, i] if pos else angle_to(goal, poses[:, 3:7])

        if region is not None and goal is not None:
            a, b = (lo[i], hi[i]) if pos else (0.0, region.tol_angle_rad)
            ax.axhspan(a, b, color=REGION_COLOR, alpha=0.16, lw=0, gid=REGION_GID,
                       label="grasp region (judged at the end)")
            ax.axhline(goal[i] if pos else 0.0, color=REGION_COLOR, lw=0.8, ls=":",
                       label="grasp goal")
        for k, d in enumerate(demos):
            t, p, _ = _split(d)
            ax.plot(t, value(p), color=DEMO_COLOR, lw=0.8,
                    label=demo_label if k == 0 else None)
        for c, (label, taus, mu, sigma) in enumerate(curves):
            col = COLORS[c % len(COLORS)]
            if pos:
                sd = np.sqrt(np.maximum(sigma[:, i, i], 0.0))
                ax.fill_between(taus, mu[:, i] - sd, mu[:, i] + sd, color=col, alpha=0.18,
                                lw=0)
            ax.plot(taus, value(mu), color=col, lw=1.7,
                    label=f"{label}: GMR mean ± 1 sigma" if pos else None)
        marked = False
        for k, e in enumerate(executions):
            t, p, corr = _split(e)
            ax.plot(t, value(p), color=EXEC_COLOR, lw=0.9, ls="--",
                    label=exec_label if k == 0 else None)
            if corr.any():
                ax.scatter(t[corr], value(p)[corr], marker="v", s=26, color=EXEC_COLOR,
                           edgecolors="black", linewidths=0.5, zorder=5, gid=CORRECTION_GID,
                           label=None if marked else "touch correction")
                marked = True
        ax.set_xlabel("tau (s)")
        if pos:
            ax.set_ylabel(f"hand {'xyz'[i]} (m, root frame)")
            ax.set_title(f"position {'xyz'[i]}")
        else:
            ax.set_ylabel("angle to the goal orientation (rad)")
            ax.set_title("orientation error")
        ax.grid(alpha=0.3)
    handles: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=min(4, len(handles)),
               fontsize=8, frameon=False)
    sub = f"task {task_name}" + (f": {_region_note(region)}" if region is not None else "")
    fig.suptitle(f"{title}\n{sub}", fontsize=11)
    rows = (len(handles) + 3) // 4
    _place(fig, bottom=0.05 + 0.045 * rows, bottom_in=0.6, left_in=0.9, right_in=0.15,
           top_in=0.9, wspace=0.33)
    return fig


def plot_trajectories(path: Path, title: str, *args: Any, **kwargs: Any) -> Path:
    """Hand position (m) and orientation error (rad) over tau (s), written to ``path``.

    ``paths`` (:class:`Paths`): the policies' predictions, drawn with 1-sigma envelopes, the
    demonstrations and the executions (touch corrections marked); ``scene`` (:class:`Scene`):
    the task, its grasp region (shaded) and goal, the legend names.
    """
    return _save(trajectory_figure(title, *args, **kwargs), path)


def hand_paths_figure(title: str, paths: Paths, *, scene: Scene) -> Any:
    """The figure of :func:`plot_hand_paths_3d` (not saved); ``scene`` needs region and goal."""
    curves, demos, executions = paths
    region, goal = scene.region, scene.goal
    if region is None or goal is None:
        raise ValueError("the 3D hand-path figure draws the grasp region: give region and goal")
    plt = _pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(7.5, 7.4))
    # drawn in the order added (the region box first), so the paths and markers stay visible
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    corners = region_corners(region, goal)
    faces = [[corners[j] for j in f] for f in
             ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))]
    box = Poly3DCollection(faces, facecolor=REGION_COLOR, alpha=0.15, edgecolor="darkgreen",
                           linewidths=0.8, gid=REGION_GID, label="grasp region")
    ax.add_collection3d(box)
    pts = [corners]
    for k, d in enumerate(demos):
        _, p, _ = _split(d)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=DEMO_COLOR, lw=0.9,
                label=scene.demo_label if k == 0 else None)
        pts.append(p[:, :3])
    for c, (label, _, mu, _) in enumerate(curves):
        ax.plot(mu[:, 0], mu[:, 1], mu[:, 2], color=COLORS[c % len(COLORS)], lw=2.0,
                label=f"{label}: GMR mean")
        pts.append(mu[:, :3])
    marked = False
    for k, e in enumerate(executions):
        _, p, corr = _split(e)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=EXEC_COLOR, lw=1.0, ls="--",
                label=scene.exec_label if k == 0 else None)
        if corr.any():
            ax.scatter(p[corr, 0], p[corr, 1], p[corr, 2], marker="v", s=22, color=EXEC_COLOR,
                       edgecolors="black", linewidths=0.4, depthshade=False, gid=CORRECTION_GID,
                       label=None if marked else "touch correction")
            marked = True
        pts.append(p[:, :3])
    ax.scatter(*np.asarray(goal[:3])[:, None], marker="*", s=80, color="darkgreen",
               depthshade=False, label="grasp goal")
    allp = np.vstack(pts)
    mid = (allp.max(0) + allp.min(0)) / 2
    half = max(float((allp.max(0) - allp.min(0)).max()) / 2 * 1.08, 0.01)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m, root frame)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(f"{title}\ntask {scene.task_name}: hand paths\n{_region_note(region)}",
                 fontsize=10)
    _place(fig, bottom=0.03 + 0.03 * ((len(labels) + 2) // 3), bottom_in=0.3, left_in=0.15,
           right_in=0.15, top_in=0.8)
    return fig


def plot_hand_paths_3d(path: Path, title: str, *args: Any, **kwargs: Any) -> Path:
    """Hand paths in 3D (m, root frame): demonstrations, each policy's GMR mean, executions
    with their touch corrections marked, and the grasp region as a box, written to ``path``.
    The other arguments are :func:`hand_paths_figure`'s (as :func:`plot_trajectories`)."""
    return _save(hand_paths_figure(title, *args, **kwargs), path)


def task_figures(folder: Path, *entry: Any) -> list[Path]:
    """The report's figures of one plot entry ``(name, title, curves, demos, executions,
    meta)`` (:func:`task_figure`'s arguments): ``{name}.png`` and, if ``meta.with_3d``,
    ``{name}_3d.png``, both with the grasp region of ``meta.task``."""
    kinds = ("2d", "3d") if entry[-1].with_3d else ("2d",)
    return [task_figure(folder, *entry, kind=k) for k in kinds]


def task_figure(
    folder: Path,
    name: str,
    title: str,
    curves: Sequence[Curve],
    demos: Sequence[np.ndarray],
    executions: Sequence[np.ndarray],
    meta: PlotMeta,
    *,
    kind: str = "2d",
) -> Path:
    """One of :func:`task_figures`' figures: ``kind`` "2d" (``{name}.png``) or "3d"
    (``{name}_3d.png``)."""
    task = TASKS[meta.task]
    scene = Scene(task.name, task.region, task.goal, meta.demo_label, meta.exec_label)
    paths = Paths(curves, demos, executions)
    if kind == "2d":
        return plot_trajectories(folder / f"{name}.png", title, paths, scene=scene)
    if kind == "3d":
        return plot_hand_paths_3d(folder / f"{name}_3d.png", title, paths, scene=scene)
    raise ValueError(f"unknown figure kind {kind!r} (2d or 3d)")


def plot_bars(
    path: Path, title: str, labels: Sequence[str], series: dict[str, Sequence[float]]
) -> Path:
    """Grouped bars of success on S (%), one group per label, one bar per series."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    n = len(series)
    x = np.arange(len(labels))
    for k, (name, vals) in enumerate(series.items()):
        ax.bar(x + (k - (n - 1) / 2) * 0.8 / n, vals, 0.8 / n, label=name)
    ax.set_xticks(x, labels)
    ax.set_ylabel("success on S (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    """Write ``fig`` as PNG (through a temporary file, so a reader never sees half a file)."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        fig.savefig(tmp, dpi=90, format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path
