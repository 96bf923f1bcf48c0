"""The grasp region a run is judged against, when the task is one of the simulated lab's.

The simulated lab (``tpc_hw.sim_backends.lab.world``) places its objects where a chosen arm
posture puts the hand, so a lab task (``ball``, ``cylinder``, ...; the ``task`` label of the
dataset's sources, :class:`~tpc_hw.policy.dataset.Source`) has a known goal pose and region:
per-axis position tolerances (m) along the object's axes. A region is given to the view and to
the recorder as ``(goal (3,) m root frame, tol_xyz (3,) m, axes (3, 3) rows in root, label)``.
Tasks outside the lab (a real robot's), and the lab's tasks placed relative to the other hand,
have none here.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

Region = tuple[Any, Any, Any, str]


def lab_region(task: str) -> tuple[str, Region] | None:
    """``(side, region)`` of the simulated lab's task ``task``, None if it is not one."""
    try:
        from tpc_hw.sim_backends.lab.world import TASKS
    except ImportError:  # an install without the simulated lab
        return None
    t = TASKS.get(task)
    if t is None:
        return None
    r = t.region
    return t.side, (t.goal[:3].copy(), tuple(r.tol_xyz), r.axes.copy(), task)


def dataset_task(dataset: Any) -> str | None:
    """The task most of the dataset's rows were taught for (None: no dataset or no label)."""
    sources = getattr(dataset, "sources", None)
    if not sources:
        return None
    task, _ = Counter(s.task for s in sources).most_common(1)[0]
    return None if task == "unknown" else str(task)


def loop_regions(loop: Any, dataset: Any) -> dict[str, Region]:
    """Arm name -> the region of the dataset's lab task, for the loop's arm on the task's side."""
    return task_regions(loop, dataset_task(dataset))


def task_regions(loop: Any, task: str | None) -> dict[str, Region]:
    """Arm name -> the region of lab task ``task``, for the loop's arm on the task's side (not
    one whose policy lives in the other hand's frame); empty for no task or not a lab task."""
    from tpc_hw.robot.models import device_side

    found = lab_region(task) if task else None
    if found is None:
        return {}
    side, region = found
    out: dict[str, Region] = {}
    for lane in getattr(loop, "lanes", ()):
        try:
            if device_side(lane.arm) == side and lane.task.relative_to is None:
                out[str(lane.name)] = region
        except (ValueError, AttributeError):
            continue
    return out
