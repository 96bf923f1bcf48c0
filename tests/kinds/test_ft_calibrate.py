"""``tpc-hw calibrate ft`` and calibration.ft_offset.measure on a simulated arm + FT sensor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tpc_hw.calibration.ft_offset import CalibrationError, FtOffset, measure
from tpc_hw.cli import main
from tpc_hw.clock import SimClock
from tpc_hw.robot.ft_load import FtLoadModel
from tpc_hw.samples import JointState, Stamp
from tpc_hw.sim_backends.arm import DEFAULT_Q0
from tpc_hw.sim_backends.ft import SimForceTorque, SimForceTorqueConfig

RIG = """
[rig]
name = "ft"
clock = "sim"

[devices.right_arm]
backend = "sim.arm"

[devices.right_arm_ft]
backend = "sim.ft"
drift_force_n_sqrt_s = 0.0
drift_torque_nm_sqrt_s = 0.0
"""


def test_cli_measures_and_saves_the_offset_of_the_still_arm(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    out = tmp_path / "ft.npz"
    assert main(["calibrate", "ft", "--rig", str(rig), "--out", str(out), "--duration", "1"]) == 0
    res = FtOffset.load(out)
    gravity = FtLoadModel().gravity_wrench(res.q)
    # the offset holds the arm's weight (plus a mounting offset of a few N at most)
    assert np.linalg.norm(res.offset[:3] - gravity[:3]) < 10.0
    np.testing.assert_allclose(res.q, DEFAULT_Q0, atol=1e-3)
    assert res.frame == "r_arm_ft"
    assert "frame r_arm_ft: offset" in capsys.readouterr().out


def test_cli_without_an_ft_device_names_the_problem(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG.split("[devices.right_arm_ft]")[0])  # an arm, no FT sensor
    assert main(["calibrate", "ft", "--rig", str(rig)]) != 0
    assert "ft" in capsys.readouterr().err


def test_cli_calibrates_the_default_rigs_ft_sensor(capsys) -> None:  # noqa: ANN001
    """The embedded default rig has every kind, its FT sensor included."""
    assert main(["calibrate", "ft", "--duration", "0.5"]) == 0
    assert "ft: frame r_arm_ft: offset" in capsys.readouterr().out


class _MovingArm:
    def __init__(self) -> None:
        self.k = 0

    def read(self) -> JointState:
        self.k += 1
        return JointState(Stamp(self.k, 0), np.full(7, 0.01 * self.k), np.zeros(7))


def test_a_moving_arm_is_refused() -> None:
    clock = SimClock()
    with SimForceTorque(SimForceTorqueConfig(), clock=clock) as ft, \
            pytest.raises(CalibrationError, match="arm moved"):
        measure(ft, 0.5, arm=_MovingArm())


def test_a_touch_during_the_measurement_is_refused_and_keeps_the_offset() -> None:
    clock = SimClock()
    with SimForceTorque(SimForceTorqueConfig(), clock=clock) as ft:
        ft.push([-0.1, 0.0, 0.04], [0.0, 0.0, -5.0], 0.2)  # lifted in the middle of the check
        with pytest.raises(CalibrationError, match="not steady"):
            measure(ft, 0.5)
        np.testing.assert_array_equal(ft.offset, np.zeros(6))
