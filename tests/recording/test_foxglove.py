"""Recordings open in Foxglove: every channel has a JSON schema its messages validate against,
the arm's links and hand are Foxglove well-known types, the URDF is attached, and the codec
channels still replay exactly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from tests.recording.helpers import record_sim
from tpc_hw.recording import foxglove
from tpc_hw.recording.reader import RecordingReader
from tpc_hw.recording.writer import Recorder
from tpc_hw.robot.kinematics import ArmModel
from tpc_hw.samples import JointState, SkinFrame, Stamp, Status
from tpc_hw.transport import codec

FOXGLOVE_ENCODINGS = {("json", "jsonschema"), ("protobuf", "protobuf"), ("cdr", "ros2msg"),
                      ("ros1", "ros1msg")}


def foxglove_parses(schema: dict, path: str = "") -> None:
    """Assert ``schema`` follows the rules of Foxglove's JSON-schema reader (foxglove/mcap,
    typescript/support/src/parseJsonSchema.ts, which Foxglove uses for ``jsonschema`` channels):
    an object with properties; each field boolean, string (optionally base64 bytes), number,
    integer, object, or an array of boolean / plain string / number / integer / object; no
    union types ("type": [...]) and no arrays of arrays."""
    assert schema.get("type") == "object", f"{path}: not an object schema"
    for name, field in schema.get("properties", {}).items():
        where = f"{path}.{name}"
        kind = field.get("type")
        if kind == "string":
            assert field.get("contentEncoding") in (None, "base64"), where
        elif kind == "object":
            foxglove_parses(field, where)
        elif kind == "array":
            item = field["items"]
            assert item.get("type") in ("boolean", "string", "number", "integer", "object"), \
                f"{where}: array of {item.get('type')!r}"
            if item["type"] == "string":
                assert "contentEncoding" not in item, where
            if item["type"] == "object":
                foxglove_parses(item, where)
        else:
            assert kind in ("boolean", "number", "integer"), f"{where}: type {kind!r}"


def test_every_schema_is_one_foxglove_reads() -> None:
    for name in foxglove.SCHEMAS:
        foxglove_parses(json.loads(foxglove.schema_bytes(name)), name)
    foxglove_parses(json.loads(foxglove.raw_schema("SkinFrame", "layout")[1]), "raw")


def check_every_channel_decodes(path: Path) -> dict[str, list[dict]]:
    """Open ``path`` with ``mcap``; assert every channel's schema is in an encoding Foxglove
    decodes and every message validates against it. Returns topic -> decoded messages."""
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.channels
        validators = {}
        for sid, schema in summary.schemas.items():
            assert schema.encoding == "jsonschema", schema.name
            doc = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(doc)
            foxglove_parses(doc, schema.name)
            validators[sid] = jsonschema.Draft202012Validator(doc)
        for ch in summary.channels.values():
            assert ch.schema_id in summary.schemas, f"{ch.topic}: no schema"
            enc = (ch.message_encoding, summary.schemas[ch.schema_id].encoding)
            assert enc in FOXGLOVE_ENCODINGS, f"{ch.topic}: {enc}"
            out[ch.topic] = []
        for schema, ch, msg in reader.iter_messages():
            obj = json.loads(msg.data)  # strict JSON: NaN would not be valid for Foxglove
            validators[schema.id].validate(obj)
            out[ch.topic].append(obj)
    return out


def _json_strict(data: bytes) -> object:
    def bad(token: str) -> None:
        raise ValueError(f"non-JSON constant {token}")
    return json.loads(data, parse_constant=bad)


@pytest.mark.parametrize("protocol", ["touchpads", "skin", "imu", "arm"])
def test_every_channel_of_a_device_recording_decodes(tmp_path: Path, protocol: str) -> None:
    path = tmp_path / "r.mcap"
    written = record_sim(path, protocol, seconds=0.5)
    msgs = check_every_channel_decodes(path)
    raw = msgs[f"tpc/rec/{protocol}/state"]
    typed = msgs[f"tpc/rec/{protocol}/state/json"]
    assert len(raw) == len(written)
    # the Foxglove view is decimated to VIEW_HZ, the codec channel keeps every sample
    period_ns = 1e9 / foxglove.VIEW_HZ
    t = [m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] for m in typed]
    t_all = [s.stamp.t_host_ns for s in written]
    gaps = np.diff(t)
    assert typed[0]["seq"] == written[0].stamp.seq
    assert gaps.min() >= period_ns
    assert gaps.max() <= period_ns + np.diff(t_all).max()
    assert {m["seq"] for m in typed} <= {s.stamp.seq for s in written}
    # the codec channel carries the payload unchanged: replay stays exact
    assert codec.decode(foxglove.raw_payload(json.dumps(raw[-1]).encode())).stamp == \
        written[-1].stamp
    got = [m.message for m in RecordingReader(path).messages()]
    assert len(got) == len(written)
    for a, b in zip(got, written, strict=True):
        assert codec.encode(a) == codec.encode(b)


def test_missing_data_is_null_not_nan_and_still_valid(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    n = 4
    s = SkinFrame(Stamp(1, 5, None, Status.PARTIAL), np.zeros(n, np.uint8),
                  np.array([1.0, np.nan, np.inf, 2.0]), np.zeros((n, 3), np.int32),
                  np.array([True, False, False, True]))
    with Recorder(path) as rec:
        rec.write_sample("tpc/r/skin/state", s, log_time_ns=5)
    msgs = check_every_channel_decodes(path)
    with open(path, "rb") as f:
        for _, _, m in make_reader(f).iter_messages():
            _json_strict(m.data)
    typed = msgs["tpc/r/skin/state/json"][0]
    assert "pressure" not in typed and typed["missing"] == ["pressure"]
    assert "t_device_s" not in typed and typed["status"] == "PARTIAL"
    assert typed["raw"] == [0, 0, 0, 0] and typed["valid"] == [True, False, False, True]
    replayed = next(iter(RecordingReader(path).messages())).message
    assert np.isnan(replayed.pressure[1]) and np.isinf(replayed.pressure[2])


def test_arm_links_and_hand_pose_are_foxglove_types_with_the_urdf_attached(
        tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    arm = ArmModel("right")
    q = np.array([-0.3, 0.4, 0.1, 0.9, -0.2, 0.1, 0.05])
    js = JointState(Stamp(3, 2_500_000_001, None, Status.OK), q, np.zeros(7), arm.joint_names)
    with Recorder(path) as rec:
        rec.write_sample("tpc/r/arm/state", js, log_time_ns=10)
        later = JointState(Stamp(4, 2_530_000_001, None, Status.OK), q, np.zeros(7),
                           arm.joint_names)
        rec.write_sample("tpc/r/arm/state", later, log_time_ns=20)
    msgs = check_every_channel_decodes(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        schemas = {ch.topic: reader.get_summary().schemas[ch.schema_id].name
                   for ch in reader.get_summary().channels.values()}
        attachments = list(reader.iter_attachments())
    assert schemas["tpc/r/arm/state/tf"] == "foxglove.FrameTransforms"
    assert schemas["tpc/r/arm/state/hand"] == "foxglove.PoseInFrame"
    assert [a.name for a in attachments] == [f"{arm.robot}.urdf"]
    assert b"<robot" in attachments[0].data
    hand = msgs["tpc/r/arm/state/hand"][0]
    assert hand["frame_id"] == "root_link"
    assert hand["timestamp"] == {"sec": 2, "nsec": 500_000_001}
    p = hand["pose"]
    pose = arm.fk(q)
    got = [p["position"][k] for k in "xyz"] + [p["orientation"][k] for k in "wxyz"]
    np.testing.assert_allclose(got, pose, atol=1e-9)
    # chaining the transforms from root_link to the hand's link reproduces FK of that link
    first, second = msgs["tpc/r/arm/state/tf"]
    assert len(second["transforms"]) < len(first["transforms"])  # static links sent once
    parent = {t["child_frame_id"]: t for t in first["transforms"]}
    import pinocchio as pin

    M = pin.SE3.Identity()
    frame = "r_hand"
    chain = []
    while frame != "root_link":
        t = parent[frame]
        chain.append(t)
        frame = t["parent_frame_id"]
    for t in reversed(chain):
        r = t["rotation"]
        R = pin.Quaternion(r["w"], r["x"], r["y"], r["z"]).toRotationMatrix()
        M = M * pin.SE3(R, np.array([t["translation"][k] for k in "xyz"]))
    np.testing.assert_allclose(np.r_[M.translation], arm.frame_pose("r_hand", q)[:3], atol=1e-9)


def test_loop_events_are_recorded_beside_the_devices(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    with Recorder(path) as rec:
        rec.record_loop_event("r", "delta", 7, tau=0.5, delta=np.r_[np.zeros(6), np.nan])
        rec.record_loop_event("r", "hold", 8, reason="stale skin", released=False)
        rec.record_loop_event("r", "timing", 9, rate_hz=100.0, compute_p50_ms=1.2,
                              compute_p99_ms=None, missed_deadlines=0)
        rec.record_policy_path("r", 10, [[0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]] * 3)
        with pytest.raises(ValueError, match="finite"):
            rec.record_policy_path("r", 11, [[np.nan] * 7])
        with pytest.raises(ValueError, match="unknown loop event"):
            rec.record_loop_event("r", "nope", 1)
        with pytest.raises(ValueError, match="missing"):
            rec.record_loop_event("r", "hold", 1, reason="x")
    msgs = check_every_channel_decodes(path)
    assert "delta" not in msgs["tpc/r/loop/delta"][0]
    assert msgs["tpc/r/loop/delta"][0]["missing"] == ["delta"]
    assert msgs["tpc/r/loop/timing"][0]["missing"] == ["compute_p99_ms"]
    assert msgs["tpc/r/loop/timing"][0]["rate_hz"] == 100.0
    assert msgs["tpc/r/loop/hold"][0]["reason"] == "stale skin"
    path_msg = msgs["tpc/r/loop/path"]
    assert len(path_msg) == 1 and len(path_msg[0]["poses"]) == 3
    assert path_msg[0]["poses"][0]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert list(RecordingReader(path).messages()) == []  # loop streams are not device samples


@pytest.mark.integration
def test_a_recording_of_tpc_hw_up_opens_with_every_channel_decodable(tmp_path: Path) -> None:
    out = tmp_path / "up.mcap"
    res = subprocess.run([sys.executable, "-m", "tpc_hw", "up", "--max-s", "2.0", "--record",
                          str(out)], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[2])
    assert res.returncode == 0, res.stderr
    msgs = check_every_channel_decodes(out)
    raw = [t for t in msgs if t.endswith("/state")]
    assert raw, sorted(msgs)
    for t in raw:  # every device stream has its typed twin (decimated to VIEW_HZ)
        assert 0 < len(msgs[t + "/json"]) <= len(msgs[t]), t
    arms = [t for t in raw
            if msgs[t + "/json"][0].get("name", [""])[0] in ("r_shoulder_pitch",
                                                              "l_shoulder_pitch")]
    assert arms, "the embedded rig records an arm"
    for t in arms:
        assert msgs[t + "/tf"] and msgs[t + "/hand"]
