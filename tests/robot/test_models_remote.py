"""A remote arm proxy carries its daemon's robot model and limits into the local kinematics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.transport.daemons import Daemon, write_rig
from tpc_hw.robot.models import arm_model_for
from tpc_hw.transport.remote import RemoteConfig, RemoteDevice

pytestmark = pytest.mark.integration
RIG = "models"
OTHER = "iCubGenova03"


def test_a_remote_arm_reports_the_daemons_model_and_limits(tmp_path: Path) -> None:
    rig = write_rig(tmp_path, RIG, {
        "right_arm": {"backend": "sim.arm", "side": "right", "rate_hz": 200.0, "model": OTHER},
    })
    with Daemon(rig, ["right_arm"]) as d:
        d.wait_ready()
        cfg = RemoteConfig(protocol="arm", device="right_arm", rig=RIG,  # type: ignore[arg-type]
                           connect=(d.endpoint,), open_timeout_s=10.0)
        arm = RemoteDevice(cfg).open()
        try:
            assert arm.model_name == OTHER
            model = arm_model_for(arm)
            assert model.robot == OTHER and model.side == "right"
            assert model.limits is arm.limits
            assert np.isfinite(arm.limits.q_max).all() and arm.limits.sources
        finally:
            arm.close()
