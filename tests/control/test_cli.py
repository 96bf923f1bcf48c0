"""The workflow from the command line on a simulated rig: teach -> derive -> execute -> mirror."""

from __future__ import annotations

import pytest

from tests.sim_rig import teach_and_derive, write_sim_rig
from tpc_hw.cli import main
from tpc_hw.control.loop import LoopResult
from tpc_hw.control.rig_session import RigSession
from tpc_hw.errors import ConfigError
from tpc_hw.interfaces import State
from tpc_hw.policy.dataset import Dataset
from tpc_hw.policy.tpc import Policy


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    rig = write_sim_rig(d / "rig.toml", "cli-test")
    demos, policy = teach_and_derive(rig, d, demos=2, duration_s=1.5, rest_s=0.3, k_max=3)
    return d, rig, demos, policy


def test_teach_and_derive_write_loadable_files(files):
    _, _, demos, policy = files
    ds = Dataset.load(demos)
    assert ds.n_executions == 2 and len(ds) == 80
    assert all(s.technique == "teleoperation" for s in ds.sources)
    p = Policy.load(policy)
    assert p.duration_s == pytest.approx(1.5, abs=0.05)


def test_teach_refuses_to_overwrite_without_append(files, capsys):
    _, rig, demos, _ = files
    assert main(["teach", "--rig", str(rig), "--out", str(demos), "--demos", "1"]) == 1
    assert "--append" in capsys.readouterr().out


def test_execute_refine_with_a_scripted_swipe_saves_the_refined_policy(files, capsys):
    d, rig, demos, policy = files
    out_p, out_d = d / "refined.npz", d / "refined_ds.npz"
    rc = main(
        [
            "execute",
            "--rig",
            str(rig),
            "--policy",
            str(policy),
            "--dataset",
            str(demos),
            "--correct",
            "refine",
            "--swipe",
            "0:0:-300:0.3:0.3",
            "--swipe",
            "2:0:300:0.3:0.3",
            "--out-policy",
            str(out_p),
            "--out-dataset",
            str(out_d),
            "--record",
            str(d / "ex.npz"),
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "completed" in text and "50 Hz" in text
    grown = Dataset.load(out_d)
    assert len(grown) == 120 and grown.is_correction[-40:].all()
    assert isinstance(Policy.load(out_p), Policy)
    ex = LoopResult.load_execution(d / "ex.npz")
    assert (
        ex.corrected.any() and not ex.followed_mean and ex.source.technique.endswith("correction")
    )


def test_execute_reuse_and_mirror(files, capsys):
    d, rig, demos, policy = files
    reused = d / "reused.npz"
    rc = main(
        [
            "execute",
            "--rig",
            str(rig),
            "--policy",
            str(policy),
            "--dataset",
            str(demos),
            "--correct",
            "reuse",
            "--swipe",
            "1:0:300:0.2:0.3",
            "--swipe",
            "3:0:-300:0.2:0.3",
            "--out-policy",
            str(reused),
        ]
    )
    assert rc == 0, capsys.readouterr().out
    left = d / "left.npz"
    assert main(["mirror", "--policy", str(reused), "--out", str(left)]) == 0
    assert Policy.load(left).arm == "left"


def test_a_bad_swipe_is_a_clear_error(files, capsys):
    _, rig, demos, policy = files
    rc = main(
        [
            "execute",
            "--rig",
            str(rig),
            "--policy",
            str(policy),
            "--swipe",
            "7:0:1",
        ]
    )
    assert rc == 2  # bad input
    assert "PAD:DU:DV:START:DURATION" in capsys.readouterr().err


def test_rig_session_opens_by_protocol_and_closes_everything(files):
    _, rig, _, _ = files
    with RigSession.open(rig, only=("arm", "imu")) as s:
        assert set(s.devices) == {"right_arm", "imu"}
        assert s.first("touchpads") is None
        assert s.arm("right") is s.arm() is s.devices["right_arm"]
        assert s.control.loop.rate_hz == 50.0
        with pytest.raises(ConfigError, match="no opened arm device 'left_arm'"):
            s.require("arm", "left_arm")
        with pytest.raises(ConfigError, match="no opened left arm"):
            s.arm("left")
        devs = list(s.devices.values())
        assert all(d.clock is s.clock for d in devs)
    assert all(d.state is State.CLOSED for d in devs)


def test_the_control_section_of_a_rig_is_validated():
    from tpc_hw.config import parse_rig

    base = {"devices": {"a": {"backend": "sim.arm"}}}
    rig = parse_rig(
        {**base, "control": {"loop": {"mode": "reuse"}, "safety": {"contact_speed_m_s": 0.1}}}
    )
    assert rig.sections["control"].loop.mode == "reuse"
    assert rig.sections["control"].safety.contact_speed_m_s == 0.1
    assert parse_rig(base).sections["control"].safety.contact_speed_m_s == 0.25  # ISO default
    with pytest.raises(ConfigError, match="control.loop.mode"):
        parse_rig({**base, "control": {"loop": {"mode": "bogus"}}})
    with pytest.raises(ConfigError, match=r"control.touchpads.k_v.*\[0.0, 1.0\]"):
        parse_rig({**base, "control": {"touchpads": {"k_v": 5.0}}})
    with pytest.raises(ConfigError, match="control.safety.speed"):
        parse_rig({**base, "control": {"safety": {"speed": 1.0}}})
