"""Key expressions, zenoh configurations and the rig's ``remote``/``[transport]`` entries."""

from __future__ import annotations

import json

import pytest
import zenoh

from tpc_hw.config import parse_rig
from tpc_hw.errors import ConfigError
from tpc_hw.transport import keys
from tpc_hw.transport.zenoh_config import (
    TransportConfig,
    check_endpoint,
    free_port,
    production_config,
    session_dict,
)


def test_keys_follow_the_agreed_layout() -> None:
    assert keys.state_key("lab", "right_arm") == "tpc/lab/right_arm/state"
    assert keys.cmd_key("lab", "right_arm") == "tpc/lab/right_arm/cmd"
    assert keys.rpc_key("lab", "skin", "status") == "tpc/lab/skin/@rpc/status"
    assert keys.alive_key("lab", "skin") == "tpc/lab/skin/@alive"
    assert keys.parse_stream_key("tpc/lab/skin/state") == ("lab", "skin", "state")


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a b", "x$y", "@rpc"])
def test_names_that_would_break_key_expressions_are_refused(bad: str) -> None:
    with pytest.raises(ConfigError):
        keys.state_key("lab", bad)


def test_unknown_rpc_method_and_foreign_keys_are_refused() -> None:
    with pytest.raises(ConfigError):
        keys.rpc_key("lab", "arm", "format_disk")
    with pytest.raises(ConfigError):
        keys.parse_stream_key("tpc/lab/arm/@rpc/status")


def test_test_config_is_peer_without_multicast_on_explicit_endpoints() -> None:
    port = free_port()
    conf = session_dict(listen=[f"tcp/127.0.0.1:{port}"], connect=["tcp/127.0.0.1:1"])
    assert conf["mode"] == "peer"
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["listen"]["endpoints"] == [f"tcp/127.0.0.1:{port}"]
    parsed = zenoh.Config.from_json5(json.dumps(conf))
    assert json.loads(parsed.get_json("scouting/multicast/enabled")) is False
    assert json.loads(parsed.get_json("mode")) == "peer"


@pytest.mark.parametrize("bad", ["127.0.0.1:7447", "tcp/127.0.0.1", "tcp/:80", "tcp/h:0",
                                 "http/h:80", "tcp/h:99999"])
def test_malformed_endpoints_are_config_errors(bad: str) -> None:
    with pytest.raises(ConfigError):
        check_endpoint(bad)


def test_production_config_is_tls_with_command_acl() -> None:
    conf = production_config(listen=["tls/0.0.0.0:7447"], root_ca_certificate="ca.pem",
                             certificate="host.pem", private_key="host.key",
                             control_host_cert_name="control-pc")
    tls = conf["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and tls["root_ca_certificate"] == "ca.pem"
    acl = conf["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    by_id = {r["id"]: r for r in acl["rules"]}
    assert by_id["cmd_put"]["key_exprs"] == ["tpc/*/*/cmd"]
    policies = {p["id"]: p for p in acl["policies"]}
    assert "cmd_put" in policies["control"]["rules"]
    assert "cmd_put" not in policies["lab"]["rules"]
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["control_host"]["cert_common_names"] == ["control-pc"]
    assert subjects["peers"]["link_protocols"] == ["tls"]
    zenoh.Config.from_json5(json.dumps(conf))  # zenoh accepts the schema
    with pytest.raises(ConfigError, match="tls/"):
        production_config(listen=["tcp/0.0.0.0:7447"], root_ca_certificate="a",
                          certificate="b", private_key="c")


def test_rig_with_remote_devices_and_transport_section() -> None:
    rig = parse_rig({
        "rig": {"name": "lab", "clock": "monotonic"},
        "transport": {"endpoints": {"right_arm": "tcp/127.0.0.1:7501"}},
        "devices": {"right_arm": {"backend": "remote", "protocol": "arm", "rig": "lab",
                                  "device": "right_arm", "connect": ["tcp/127.0.0.1:7501"]},
                    "skin": {"backend": "remote", "protocol": "skin", "device": "skin"}},
    })
    assert rig.devices["right_arm"].protocol == "arm"
    assert rig.devices["skin"].protocol == "skin"
    assert rig.devices["right_arm"].config.connect == ("tcp/127.0.0.1:7501",)
    assert isinstance(rig.sections["transport"], TransportConfig)
    with pytest.raises(ConfigError, match="protocol"):
        parse_rig({"devices": {"x": {"backend": "remote", "protocol": "laser", "device": "x"}}})


FORGETFUL = """
from tpc_hw.transport.zenoh_config import free_port, open_session, session_dict
s = open_session(session_dict(listen=[f"tcp/127.0.0.1:{free_port()}"]))
s.declare_subscriber("tpc/x/y/state", lambda sample: None)
s.liveliness().declare_token("tpc/x/y/@alive")
print("done", flush=True)
"""


def test_a_program_that_forgets_to_close_its_session_still_exits() -> None:
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", FORGETFUL], capture_output=True, text=True,
                         timeout=30)  # without the exit hook this hangs forever
    assert res.returncode == 0 and "done" in res.stdout
