"""``tpc-hw up``'s control-host rig keeps where each device is mounted (``mounted_on``), so
corrections and the FT guard go to the same arm over Zenoh as in one process."""

from __future__ import annotations

import tomllib

from tests.sim_rig import TWO_ARMS_TWO_PADS
from tpc_hw.cli.up import proxy_rig, proxy_rig_toml
from tpc_hw.config import parse_rig


def test_the_proxy_rig_and_its_printed_file_keep_mounted_on():
    rig = parse_rig(tomllib.loads(TWO_ARMS_TWO_PADS), source="two_arms.toml")
    endpoints = {name: f"tcp/127.0.0.1:{7450 + i}" for i, name in enumerate(rig.devices)}
    client = proxy_rig(rig, endpoints)
    assert {n: s.backend for n, s in client.devices.items()} == dict.fromkeys(rig.devices,
                                                                             "remote")
    for printed in (client, parse_rig(tomllib.loads(proxy_rig_toml(client)), source="p.toml")):
        assert printed.devices["pads_l"].mounted_on == "left_arm"
        assert printed.devices["pads_r"].mounted_on == "right_arm"
        assert printed.devices["left_arm"].mounted_on is None
