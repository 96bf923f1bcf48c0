"""Foxglove-readable channels of a tpc-hw recording: JSON messages with JSON-schema schemas.

Foxglove (and any MCAP tool) decodes a channel whose message encoding is ``json`` and whose
schema encoding is ``jsonschema``; it recognises its well-known types by the schema *name*
(``foxglove.FrameTransforms``, ``foxglove.PoseInFrame``, ...) and then draws them in the 3D
panel. This module writes, for every recorded sample, these channels beside the exact raw one:

Each state stream's Foxglove channels are decimated to :data:`VIEW_HZ` (by ``t_host_ns``);
commands and faults are all written.

* ``<key>/json``: the sample as typed JSON (schema ``tpc_hw.<Type>``: joints, skin, touchpads,
  IMUs, FT wrenches, arm commands, faults), for Plot / Raw Messages / State panels;
* for an arm's ``JointState`` (joint names ``r_*``/``l_*`` of one iCub arm):
  ``<key>/tf`` (``foxglove.FrameTransforms``: every URDF link that moves with the arm, parent
  link -> child link, from forward kinematics with pinocchio on the icub-models URDF, see
  :class:`tpc_hw.robot.kinematics.ArmModel`; the links that do not move are sent once, with the
  first sample) and ``<key>/hand`` (``foxglove.PoseInFrame``: the hand frame ``*_hand_dh_frame``
  in ``root_link``). The URDF itself is attached to the file (MCAP attachment
  ``<robot>.urdf``, media type ``application/xml``).

The raw channel keeps the transport codec bytes (base64 in a one-field JSON object, schema
``tpc_hw.codec.<Type>``), so replay stays bit-exact: JSON has no NaN (missing data is written
as ``null`` in the typed channels) and no fixed-width dtypes, so the typed channels alone could
not give back the recorded samples exactly.

Loop streams (prediction, delta, corrections, holds, timing) are not published by the loop over
zenoh; :func:`loop_event` builds their messages and ``Recorder.record_loop_event`` writes them
(``tpc/<rig>/loop/<event>``); ``Recorder.record_policy_path`` writes a policy's mean path as
``foxglove.PosesInFrame`` (``tpc/<rig>/loop/path``).

The Foxglove schemas are written here from the public message-schema reference
(https://docs.foxglove.dev/docs/visualization/message-schemas/introduction and the JSON-schema
definitions in the foxglove-sdk repository, ``schemas/jsonschema/*.json``): timestamps are
``{"sec", "nsec"}`` objects, vectors ``{"x","y","z"}``, quaternions ``{"x","y","z","w"}``. No
installable package ships them as JSON (``foxglove-sdk`` and ``foxglove-schemas-protobuf`` carry
protobuf/flatbuffer descriptors only), hence by hand. Units: m, rad, s, N, N·m as in
:mod:`tpc_hw.samples`.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable, Iterable
from typing import Any
from xml.etree import ElementTree

import numpy as np

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
JSON_SUFFIX, TF_SUFFIX, HAND_SUFFIX = "/json", "/tf", "/hand"
ROOT_FRAME = "root_link"
VIEW_HZ = 50.0
"""Most messages per second of each state stream on its Foxglove channels (a viewer needs no
more; FK and JSON cost ~1 ms per arm sample): the codec channel keeps every sample."""
LOOP_TOPIC = "tpc/{rig}/loop/{event}"

# -- schema building blocks ---------------------------------------------------------------------
_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}


def _time(desc: str) -> dict[str, Any]:
    return {"type": "object", "title": "time", "description": desc,
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}


def _xyz(title: str, desc: str, keys: str = "xyz") -> dict[str, Any]:
    return {"title": title, "description": desc, "type": "object",
            "properties": {k: _NUM for k in keys}}


def _vector3(desc: str) -> dict[str, Any]:
    return _xyz("foxglove.Vector3", desc)


def _quaternion(desc: str) -> dict[str, Any]:
    return _xyz("foxglove.Quaternion", desc, "xyzw")


def _pose(desc: str) -> dict[str, Any]:
    return {"title": "foxglove.Pose", "description": desc, "type": "object",
            "properties": {"position": _vector3("position, m"),
                           "orientation": _quaternion("orientation")}}


def _array(item: dict[str, Any], desc: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": item}
    return {**out, "description": desc} if desc else out


_MISSING = _array(_STR, "fields left out of this message: some of their values were NaN or "
                  "infinite (no data); JSON has no NaN")


def _required(props: dict[str, dict[str, Any]]) -> list[str]:
    """Fields always present: every one but numbers (left out when missing) and taxel_ids."""
    def numeric(spec: dict[str, Any]) -> bool:
        while spec.get("type") == "array":
            spec = spec["items"]
        return spec.get("type") == "number" or spec.get("title") in (
            "foxglove.Vector3", "foxglove.Quaternion")
    return [k for k, v in props.items() if not numeric(v) and k != "taxel_ids"]


def _typed(name: str, desc: str, fields: dict[str, dict[str, Any]]) -> dict[str, Any]:
    props = {"timestamp": _time("t_host_ns of the sample (host clock)"),
             "seq": _INT, "status": {"type": "string", "description": "tpc_hw Status name"},
             "t_device_s": {**_NUM, "description": "device time, s (absent: none)"},
             "missing": _MISSING, **fields}
    return {"title": name, "description": desc, "type": "object", "properties": props,
            "required": _required(props)}


_POSE_IN_FRAME = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {"timestamp": _time("Timestamp of pose"),
                   "frame_id": {**_STR, "description": "Frame of reference for pose"},
                   "pose": _pose("Pose in 3D space")},
}
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms",
        "description": "An array of FrameTransform messages",
        "type": "object",
        "properties": {"transforms": _array({
            "title": "foxglove.FrameTransform",
            "description": "A transform between two reference frames in 3D space",
            "type": "object",
            "properties": {
                "timestamp": _time("Timestamp of transform"),
                "parent_frame_id": {**_STR, "description": "Name of the parent frame"},
                "child_frame_id": {**_STR, "description": "Name of the child frame"},
                "translation": _vector3("Translation component of the transform"),
                "rotation": _quaternion("Rotation component of the transform"),
            }}, "Array of transforms")},
    },
    "foxglove.PoseInFrame": _POSE_IN_FRAME,
    "foxglove.PosesInFrame": {
        "title": "foxglove.PosesInFrame",
        "description": "An array of timestamped poses for an object or reference frame in 3D space",
        "type": "object",
        "properties": {"timestamp": _time("Timestamp of pose"),
                       "frame_id": {**_STR, "description": "Frame of reference for pose"},
                       "poses": _array(_pose("Pose"), "Poses in 3D space")},
    },
    "tpc_hw.JointState": _typed("tpc_hw.JointState", "joint positions and velocities", {
        "name": _array(_STR), "position": _array(_NUM, "rad"),
        "velocity": _array(_NUM, "rad/s")}),
    "tpc_hw.SkinFrame": _typed("tpc_hw.SkinFrame", "one frame of the skin taxels", {
        "raw": _array({"type": "integer", "minimum": 0, "maximum": 255}, "raw 8-bit reading"),
        "pressure": _array(_NUM, "compensated pressure, 0 = no touch, 0..255 scale"),
        "valid": _array(_BOOL),
        "taxel_ids": _array({"type": "object", "properties": {
            "board": _INT, "triangle": _INT, "taxel": _INT}},
            "(CAN board id, triangle on the board, taxel 0..11) per taxel; only in the first "
            "frame of a stream and when the layout changes")}),
    "tpc_hw.TouchFrame": _typed("tpc_hw.TouchFrame", "touchpad motion since the last frame", {
        "pads": _array(_STR), "du": _array(_NUM, "px"), "dv": _array(_NUM, "px"),
        "contact": _array(_BOOL)}),
    "tpc_hw.ImuFrame": _typed("tpc_hw.ImuFrame", "orientation and motion of the IMU segments", {
        "segments": _array(_STR),
        "orientation": _array(_quaternion("segment orientation (sensor frame)")),
        "acc": _array(_vector3("m/s^2")), "gyro": _array(_vector3("rad/s")),
        "counter": _array(_INT)}),
    "tpc_hw.WrenchFrame": _typed("tpc_hw.WrenchFrame", "6-axis force-torque reading", {
        "frame_id": _STR, "force": _array(_NUM, "N"),
        "torque": _array(_NUM, "N·m")}),
    "tpc_hw.ArmCommand": _typed("tpc_hw.ArmCommand", "an arm command", {
        "kind": _STR, "values": _array(_NUM, "rad/s (velocity) or rad (position)")}),
    "tpc_hw.AcceptedCommand": _typed("tpc_hw.AcceptedCommand", "a command the daemon took", {
        "kind": _STR, "values": _array(_NUM, "rad/s or rad"), "client": _STR,
        "session": _STR}),
    "tpc_hw.Fault": _typed("tpc_hw.Fault", "a device fault", {"error": _STR, "message": _STR}),
}
# Loop streams (written by Recorder.record_loop_event): timestamp is the loop clock.
_LOOP_FIELDS: dict[str, dict[str, dict[str, Any]]] = {
    "prediction": {"tau": _NUM, "mean": _array(_NUM, "GMR mean pose [x,y,z,qw,qx,qy,qz]"),
                   "target": _array(_NUM, "commanded pose")},
    "delta": {"tau": _NUM, "delta": _array(_NUM, "accumulated correction (7,)")},
    "correction": {"tau": _NUM, "source": _STR,
                   "delta_eps": _array(_NUM, "this correction (7,)")},
    "hold": {"reason": _STR, "released": _BOOL},
    "timing": {"rate_hz": _NUM, "compute_p50_ms": _NUM,
               "compute_p99_ms": _NUM, "missed_deadlines": _INT},
}
for _event, _fields in _LOOP_FIELDS.items():
    _props = {"timestamp": _time("loop clock"), **_fields}
    _props = {**_props, "missing": _MISSING}
    SCHEMAS[f"tpc_hw.loop.{_event}"] = {"title": f"tpc_hw.loop.{_event}", "type": "object",
                                        "properties": _props, "required": _required(_props)}
LOOP_EVENTS = tuple(_LOOP_FIELDS)


def schema_bytes(name: str) -> bytes:
    """The JSON-schema text of ``name`` (a key of :data:`SCHEMAS`)."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


def raw_schema(type_name: str, layout: str) -> tuple[str, bytes]:
    """Name and JSON schema of the raw channel of ``type_name``: ``{"codec": base64}``;
    ``layout`` (the codec layout text) goes in the description."""
    name = f"tpc_hw.codec.{type_name}"
    schema = {"title": name, "type": "object", "description": layout,
              "properties": {"codec": {"type": "string", "contentEncoding": "base64",
                                       "description": "tpc_hw.transport.codec payload"}},
              "required": ["codec"]}
    return name, json.dumps(schema, separators=(",", ":")).encode()


def raw_message(payload: bytes) -> bytes:
    """JSON message of a raw channel carrying the codec ``payload`` unchanged."""
    return b'{"codec":"' + base64.b64encode(payload) + b'"}'


def raw_payload(data: bytes) -> bytes:
    """The codec payload of a raw-channel JSON message (ValueError if it is not one)."""
    obj = json.loads(data)
    if not isinstance(obj, dict) or not isinstance(obj.get("codec"), str):
        raise ValueError("not a tpc-hw raw message (no 'codec' string)")
    return base64.b64decode(obj["codec"], validate=True)


def dumps(obj: Any) -> bytes:
    """Compact JSON; NaN/inf are refused (they must have been made null)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# -- converters (one per sample type) ------------------------------------------------------------
def _floats(a: Any) -> list[float] | None:
    """The values as a list, None if any is NaN/inf (the field is then left out)."""
    arr = np.asarray(a, dtype=float).ravel()
    return arr.tolist() if np.isfinite(arr).all() else None


def _put(obj: dict[str, Any], key: str, value: Any) -> None:
    """``obj[key] = value`` unless value is None (missing data): then listed in ``missing``."""
    if value is None:
        obj["missing"].append(key)
    else:
        obj[key] = value


def _time_of(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(max(0, int(t_ns)), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _head(s: Any) -> dict[str, Any]:
    st = s.stamp
    out: dict[str, Any] = {"timestamp": _time_of(st.t_host_ns), "seq": int(st.seq),
                           "status": st.status.name, "missing": []}
    if st.t_device_s is not None and np.isfinite(st.t_device_s):
        out["t_device_s"] = float(st.t_device_s)
    return out


def _xyz_list(a: Any, keys: str) -> list[dict[str, float]] | None:
    rows = np.asarray(a, dtype=float).reshape(-1, len(keys))
    if not np.isfinite(rows).all():
        return None
    return [dict(zip(keys, r, strict=True)) for r in rows.tolist()]


def joint_state_json(s: Any) -> dict[str, Any]:
    out = {**_head(s), "name": list(s.names)}
    _put(out, "position", _floats(s.q))
    _put(out, "velocity", _floats(s.dq))
    return out


def skin_json(s: Any) -> dict[str, Any]:
    out = {**_head(s), "raw": np.asarray(s.raw).tolist(),
           "valid": np.asarray(s.valid, dtype=bool).tolist(),
           "taxel_ids": [{"board": b, "triangle": t, "taxel": x}
                         for b, t, x in np.asarray(s.taxel_ids).reshape(-1, 3).tolist()]}
    _put(out, "pressure", _floats(s.pressure))
    return out


def touch_json(s: Any) -> dict[str, Any]:
    out = {**_head(s), "pads": list(s.pads),
           "contact": np.asarray(s.contact, dtype=bool).tolist()}
    _put(out, "du", _floats(s.du))
    _put(out, "dv", _floats(s.dv))
    return out


def imu_json(s: Any) -> dict[str, Any]:
    quat_xyzw = np.asarray(s.quat, dtype=float).reshape(-1, 4)[:, [1, 2, 3, 0]]  # wxyz -> xyzw
    out = {**_head(s), "segments": list(s.segments), "counter": np.asarray(s.counter).tolist()}
    _put(out, "orientation", _xyz_list(quat_xyzw, "xyzw"))
    _put(out, "acc", _xyz_list(s.acc, "xyz"))
    _put(out, "gyro", _xyz_list(s.gyro, "xyz"))
    return out


def wrench_json(s: Any) -> dict[str, Any]:
    out = {**_head(s), "frame_id": str(s.frame)}
    _put(out, "force", _floats(s.force))
    _put(out, "torque", _floats(s.torque))
    return out


def arm_command_json(s: Any) -> dict[str, Any]:
    out = {**_head(s), "kind": str(s.kind)}
    _put(out, "values", _floats(s.values))
    return out


def accepted_json(s: Any) -> dict[str, Any]:
    return {**arm_command_json(s), "client": str(s.client), "session": str(s.session)}


def fault_json(s: Any) -> dict[str, Any]:
    return {**_head(s), "error": str(s.error), "message": str(s.message)}


CONVERTERS: dict[str, Callable[[Any], dict[str, Any]]] = {
    "JointState": joint_state_json, "SkinFrame": skin_json, "TouchFrame": touch_json,
    "ImuFrame": imu_json, "WrenchFrame": wrench_json, "ArmCommand": arm_command_json,
    "AcceptedCommand": accepted_json, "Fault": fault_json,
}


def loop_event(event: str, t_ns: int, **fields: Any) -> dict[str, Any]:
    """Message of loop stream ``event`` (one of :data:`LOOP_EVENTS`) at loop time ``t_ns``;
    arrays become lists; a number or array with NaN/inf (or None) is left out and named in
    ``missing``. ValueError on an unknown event or a field not given."""
    if event not in _LOOP_FIELDS:
        raise ValueError(f"unknown loop event {event!r} (one of {', '.join(LOOP_EVENTS)})")
    want = _LOOP_FIELDS[event]
    missing = set(want) - set(fields)
    extra = set(fields) - set(want)
    if missing or extra:
        raise ValueError(f"loop event {event!r}: missing {sorted(missing)}, unknown "
                         f"{sorted(extra)}")
    out: dict[str, Any] = {"timestamp": _time_of(t_ns), "missing": []}
    for k, v in fields.items():
        spec = want[k]
        if spec.get("type") == "array":
            _put(out, k, _floats(v))
        elif spec.get("type") == "number":
            _put(out, k, None if v is None or not np.isfinite(v) else float(v))
        elif spec is _INT:
            out[k] = int(v)
        elif spec is _BOOL:
            out[k] = bool(v)
        else:
            out[k] = str(v)
    return out


def poses_in_frame(t_ns: int, poses: Any, frame_id: str = ROOT_FRAME) -> dict[str, Any]:
    """``foxglove.PosesInFrame`` of 7-D poses (N, 7) ``[x, y, z, qw, qx, qy, qz]`` (m, wxyz) in
    ``frame_id`` (e.g. the GMR mean path of a policy); ValueError on a non-finite pose."""
    arr = np.asarray(poses, dtype=float).reshape(-1, 7)
    if not np.isfinite(arr).all():
        raise ValueError("poses must be finite")
    out = [{"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}
           for x, y, z, qw, qx, qy, qz in arr.tolist()]
    return {"timestamp": _time_of(t_ns), "frame_id": frame_id, "poses": out}


# -- arm frames ------------------------------------------------------------------------------------
class ArmFrames:
    """URDF link transforms and hand pose of one iCub arm from its joint positions (rad)."""

    def __init__(self, side: str) -> None:
        import pinocchio as pin

        from tpc_hw.robot.kinematics import ArmModel, pose_from_placement, urdf_path

        self._pin = pin
        self._pose = pose_from_placement
        self.arm = ArmModel(side)  # type: ignore[arg-type]
        self.urdf_path = urdf_path(self.arm.robot)
        model = self.arm.model
        # The link tree comes from the URDF's joints (parent link -> child link): the reduced
        # model's locked joints lose their parentFrame links in pinocchio.
        links: list[tuple[int, int]] = []  # (link frame, parent link frame)
        for joint in ElementTree.parse(self.urdf_path).getroot().iter("joint"):
            parent, child = joint.find("parent"), joint.find("child")
            if parent is None or child is None:
                continue
            names = parent.get("link", ""), child.get("link", "")
            if all(model.existFrame(n, pin.FrameType.BODY) for n in names):
                links.append((model.getFrameId(names[1], pin.FrameType.BODY),
                              model.getFrameId(names[0], pin.FrameType.BODY)))
        # A link moves with the arm iff it hangs from one of the seven arm joints.
        self._moving = [(c, p) for c, p in links if model.frames[c].parentJoint > 0]
        self._static = [(c, p) for c, p in links if model.frames[c].parentJoint == 0]
        self._hand = model.getFrameId(self.arm.ee_frame)
        self.static_sent = False

    def _transforms(self, pairs: Iterable[tuple[int, int]], t: dict[str, int]
                    ) -> list[dict[str, Any]]:
        model, data = self.arm.model, self.arm.data
        out = []
        to_xyzquat = self._pin.SE3ToXYZQUAT
        for c, p in pairs:
            x, y, z, qx, qy, qz, qw = to_xyzquat(data.oMf[p].actInv(data.oMf[c])).tolist()
            out.append({"timestamp": t, "parent_frame_id": model.frames[p].name,
                        "child_frame_id": model.frames[c].name,
                        "translation": {"x": x, "y": y, "z": z},
                        "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}})
        return out

    def messages(self, q: np.ndarray, t_ns: int) -> tuple[dict[str, Any], dict[str, Any]]:
        """(FrameTransforms, PoseInFrame of the hand) at joint positions ``q`` (7,) rad."""
        pin, model, data = self._pin, self.arm.model, self.arm.data
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        t = _time_of(t_ns)
        pairs = self._moving if self.static_sent else self._static + self._moving
        self.static_sent = True
        tf = {"transforms": self._transforms(pairs, t)}
        M = data.oMf[self._hand]
        x, y, z, qw, qx, qy, qz = self._pose(M.translation, M.rotation).tolist()
        hand = {"timestamp": t, "frame_id": ROOT_FRAME,
                "pose": {"position": {"x": x, "y": y, "z": z},
                         "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}}
        return tf, hand


def _arm_side(names: tuple[str, ...]) -> str | None:
    from tpc_hw.robot.limits import arm_joint_names

    for side in ("right", "left"):
        if tuple(names) == arm_joint_names(side):  # type: ignore[arg-type]
            return side
    return None


class FoxgloveStreams:
    """Turn recorded samples into Foxglove-channel messages: ``convert(topic, sample)`` gives
    ``[(topic, schema name, JSON bytes), ...]``; ``take_attachments()`` the files to attach
    (the URDF, once an arm is seen). Not thread-safe (the Recorder calls it under its lock)."""

    def __init__(self, max_hz: float = VIEW_HZ) -> None:
        if not max_hz >= 0:
            raise ValueError(f"max_hz must be >= 0, got {max_hz!r}")
        self._period_ns = 0 if max_hz == 0 else round(1e9 / max_hz)
        self._last_ns: dict[str, int] = {}
        self._taxels: dict[str, np.ndarray] = {}
        self._arms: dict[str, ArmFrames | None] = {}
        self._attach: list[tuple[str, str, bytes]] = []
        self._attached: set[str] = set()

    def _arm(self, topic: str, names: tuple[str, ...]) -> ArmFrames | None:
        if topic not in self._arms:
            side = _arm_side(names)
            arm = ArmFrames(side) if side is not None else None
            self._arms[topic] = arm
            if arm is not None and arm.urdf_path not in self._attached:
                self._attached.add(arm.urdf_path)
                with open(arm.urdf_path, "rb") as f:
                    self._attach.append((f"{arm.arm.robot}.urdf", "application/xml", f.read()))
        return self._arms[topic]

    def convert(self, topic: str, sample: Any) -> list[tuple[str, str, bytes]]:
        type_name = type(sample).__name__
        conv = CONVERTERS.get(type_name)
        if conv is None:
            return []
        if topic.endswith("/state") and self._period_ns:
            t, last = int(sample.stamp.t_host_ns), self._last_ns.get(topic)
            if last is not None and 0 <= t - last < self._period_ns:
                return []  # decimated: the codec channel has every sample
            self._last_ns[topic] = t
        obj = conv(sample)
        if type_name == "SkinFrame":  # the layout only when it is new (first frame, change)
            prev = self._taxels.get(topic)
            if prev is not None and np.array_equal(prev, sample.taxel_ids):
                del obj["taxel_ids"]
            else:
                self._taxels[topic] = np.array(sample.taxel_ids, copy=True)
        out = [(topic + JSON_SUFFIX, f"tpc_hw.{type_name}", dumps(obj))]
        if type_name == "JointState" and topic.endswith("/state"):
            arm = self._arm(topic, tuple(sample.names))
            q = np.asarray(sample.q, dtype=float)
            if arm is not None and q.shape == (7,) and np.isfinite(q).all():
                tf, hand = arm.messages(q, sample.stamp.t_host_ns)
                out.append((topic + TF_SUFFIX, "foxglove.FrameTransforms", dumps(tf)))
                out.append((topic + HAND_SUFFIX, "foxglove.PoseInFrame", dumps(hand)))
        return out

    def take_attachments(self) -> list[tuple[str, str, bytes]]:
        out, self._attach = self._attach, []
        return out
