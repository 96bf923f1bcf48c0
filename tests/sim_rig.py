"""The all-simulated rig (right arm, touchpads, IMU; 50 Hz loop) the command-line tests run, and
the policy they start from, taught and derived through :func:`tpc_hw.cli.main` as a user would.
"""

from __future__ import annotations

from pathlib import Path

from tpc_hw.cli import main

SIM_DEVICES = """
[devices.right_arm]
backend = "sim.arm"
side = "right"

[devices.touchpads]
backend = "sim.touchpads"

[devices.imu]
backend = "sim.imu"

[control.loop]
rate_hz = 50.0
"""


def write_sim_rig(path: Path, name: str, clock: str = "sim") -> Path:
    """The rig file at ``path``: ``[rig] name/clock`` then :data:`SIM_DEVICES`."""
    path.write_text(f'[rig]\nname = "{name}"\nclock = "{clock}"\n' + SIM_DEVICES)
    return path


def teach_and_derive(rig: Path, folder: Path, *, demos: int, duration_s: float, rest_s: float,
                     k_max: int, n_points: int = 40) -> tuple[Path, Path]:
    """``tpc-hw teach`` then ``tpc-hw derive`` into ``folder``; (demos.npz, policy.npz)."""
    dataset, policy = folder / "demos.npz", folder / "policy.npz"
    taught = main(["teach", "--rig", str(rig), "--out", str(dataset), "--demos", str(demos),
                   "--duration", str(duration_s), "--rest", str(rest_s),
                   "--n-points", str(n_points)])
    assert taught == 0
    assert main(["derive", str(dataset), "--out", str(policy), "--k-max", str(k_max)]) == 0
    return dataset, policy


SIM_RIGHT_ARM = """
[rig]
clock = "sim"
[devices.right_arm]
backend = "sim.arm"
side = "right"
"""
"""A simulated rig of one right arm, to extend with the devices a test needs."""

TWO_ARMS_TWO_PADS = SIM_RIGHT_ARM + """
[devices.left_arm]
backend = "sim.arm"
side = "left"
[devices.pads_r]
backend = "sim.touchpads"
mounted_on = "right_arm"
[devices.pads_l]
backend = "sim.touchpads"
mounted_on = "left_arm"
"""
"""Both simulated arms, each with its own touchpads (``mounted_on``)."""
