"""A small policy taught on the embedded rig (simulated clock: a second or two)."""

from __future__ import annotations

from typing import Any

from tpc_hw.control import workflow
from tpc_hw.control.rig_session import RigSession
from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset


def taught_policy(side: str = "right", duration_s: float = 2.0, task: str = "unknown"
                  ) -> tuple[Any, Any]:
    """(policy, dataset) from two scripted teleoperated demonstrations of ``side``'s arm,
    labelled with ``task``."""
    from tpc_hw.policy.dataset import Source

    only = (f"{side}_arm", "imu" if side == "right" else "imu_left")
    with RigSession.open(None, only=only) as s:
        res = workflow.teach(s, side=side, n_demos=2, duration_s=duration_s, rest_s=0.3,
                             on_event=lambda m: None)
    ds = Dataset.from_demonstrations([r.demonstration for r in res], n_points=40,
                                      source=Source(task=task))
    return tpc.derive(ds, k_range=range(1, 3)), ds
