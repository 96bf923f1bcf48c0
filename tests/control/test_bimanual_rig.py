"""The rig says which arm a touchpad is mounted on (``[devices.NAME] mounted_on``)."""

from __future__ import annotations

import tomllib

import pytest

from tests.sim_rig import TWO_ARMS_TWO_PADS
from tpc_hw.config import parse_rig
from tpc_hw.control.rig_session import RigSession
from tpc_hw.control.workflow import pads_for
from tpc_hw.errors import ConfigError

RIG = TWO_ARMS_TWO_PADS


def test_touchpads_go_to_the_arm_they_are_mounted_on():
    rig = parse_rig(tomllib.loads(RIG), source="two_arms.toml")
    assert rig.devices["pads_l"].mounted_on == "left_arm"
    with RigSession.open(rig) as s:
        pads = pads_for(s, ["right_arm", "left_arm"])
        assert pads["left_arm"] is s.devices["pads_l"]
        assert pads["right_arm"] is s.devices["pads_r"]
        assert pads_for(s, ["left_arm"]) == {"left_arm": s.devices["pads_l"]}


@pytest.mark.parametrize(
    ("value", "match"),
    [('"head"', "no arm device 'head' in this rig; its arms: right_arm, left_arm"),
     ("3", "expected the name of an arm device")],
)
def test_a_bad_mounted_on_names_the_file_and_key(value, match):
    text = RIG.replace('mounted_on = "left_arm"', f"mounted_on = {value}")
    with pytest.raises(ConfigError, match=match) as err:
        parse_rig(tomllib.loads(text), source="two_arms.toml")
    assert str(err.value).startswith("two_arms.toml: key 'devices.pads_l.mounted_on'")


def test_an_arm_is_not_mounted_on_an_arm():
    text = RIG.replace('side = "left"', 'side = "left"\nmounted_on = "right_arm"')
    with pytest.raises(ConfigError, match="key 'devices.left_arm.mounted_on'"):
        parse_rig(tomllib.loads(text), source="two_arms.toml")


def test_with_two_arms_an_unmounted_touchpad_must_say_where_it_is():
    text = RIG.replace('mounted_on = "left_arm"\n', "")
    with RigSession.open(parse_rig(tomllib.loads(text), source="two_arms.toml")) as s:
        with pytest.raises(ConfigError, match="key 'devices.pads_l.mounted_on'"):
            pads_for(s, ["right_arm", "left_arm"])
        assert pads_for(s, ["left_arm"]) == {"left_arm": s.devices["pads_l"]}  # one arm: fine
