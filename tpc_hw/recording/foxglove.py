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
(``tpc/<rig>/loop/<event>``, per arm ``tpc/<rig>/loop/<arm>/<event>``);
``Recorder.record_policy_path`` writes a policy's mean path as ``foxglove.PosesInFrame``
(``.../path``). ``writer.LoopRecorder`` records a running loop's own streams through its
``on_event`` hook, the commanded pose as ``foxglove.PoseInFrame`` (``.../target``) and, as
``foxglove.SceneUpdate`` (``.../scene``), the policy's 2-sigma position envelope
(:func:`scene_envelope`), the grasp region a task is judged against (:func:`scene_region`) and
the corrections as arrows where they happened (:func:`scene_arrows`).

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
LOOP_ARM_TOPIC = "tpc/{rig}/loop/{arm}/{event}"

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
_COLOR = {"title": "foxglove.Color", "type": "object",
          "properties": {k: _NUM for k in "rgba"}, "description": "RGBA, 0..1"}
_DURATION = {"title": "duration", "type": "object",
             "properties": {"sec": _INT, "nsec": {"type": "integer", "minimum": 0}}}


def _primitive(title: str, fields: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return {"title": title, "type": "object",
            "properties": {"pose": _pose("pose of the primitive in the entity frame"),
                           **fields, "color": _COLOR}}


_POINT3 = _xyz("foxglove.Point3", "m")
_SCENE_ENTITY = {
    "title": "foxglove.SceneEntity", "type": "object",
    "description": "A visual element in a 3D scene (only the primitives listed)",
    "properties": {
        "timestamp": _time("Timestamp of the entity"),
        "frame_id": {**_STR, "description": "Frame of reference"},
        "id": {**_STR, "description": "Identifier, unique within its topic"},
        "lifetime": {**_DURATION, "description": "how long it shows (0: until replaced)"},
        "frame_locked": _BOOL,
        "metadata": _array({"title": "foxglove.KeyValuePair", "type": "object",
                            "properties": {"key": _STR, "value": _STR}}),
        "arrows": _array(_primitive("foxglove.ArrowPrimitive", {
            "shaft_length": _NUM, "shaft_diameter": _NUM, "head_length": _NUM,
            "head_diameter": _NUM})),
        "cubes": _array(_primitive("foxglove.CubePrimitive", {"size": _vector3("m")})),
        "spheres": _array(_primitive("foxglove.SpherePrimitive", {"size": _vector3("m")})),
        "cylinders": _array(_primitive("foxglove.CylinderPrimitive", {
            "size": _vector3("m"), "bottom_scale": _NUM, "top_scale": _NUM})),
        "lines": _array(_primitive("foxglove.LinePrimitive", {
            "type": {**_INT, "description": "0 strip, 1 loop, 2 list"}, "thickness": _NUM,
            "scale_invariant": _BOOL, "points": _array(_POINT3), "colors": _array(_COLOR),
            "indices": _array(_INT)})),
        "triangles": _array(_primitive("foxglove.TriangleListPrimitive", {
            "points": _array(_POINT3), "colors": _array(_COLOR), "indices": _array(_INT)})),
        "texts": _array(_primitive("foxglove.TextPrimitive", {
            "billboard": _BOOL, "font_size": _NUM, "scale_invariant": _BOOL, "text": _STR})),
        "models": _array(_primitive("foxglove.ModelPrimitive", {
            "scale": _vector3(""), "override_color": _BOOL, "url": _STR, "media_type": _STR,
            "data": {**_STR, "contentEncoding": "base64"}})),
    },
}
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate", "type": "object",
        "description": "An update to the entities displayed in a 3D scene",
        "properties": {
            "deletions": _array({"title": "foxglove.SceneEntityDeletion", "type": "object",
                                 "properties": {"timestamp": _time("deletion time"),
                                                "type": {**_INT, "description": "0 id, 1 all"},
                                                "id": _STR}}),
            "entities": _array(_SCENE_ENTITY)},
    },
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


def _with_arrays(s: Any, fixed: dict[str, Any], **arrays: Any) -> dict[str, Any]:
    """The sample's head, ``fixed`` fields, then each of ``arrays`` as floats (or missing)."""
    out = {**_head(s), **fixed}
    for key, value in arrays.items():
        _put(out, key, _floats(value))
    return out


def joint_state_json(s: Any) -> dict[str, Any]:
    return _with_arrays(s, {"name": list(s.names)}, position=s.q, velocity=s.dq)


def skin_json(s: Any) -> dict[str, Any]:
    out = {**_head(s), "raw": np.asarray(s.raw).tolist(),
           "valid": np.asarray(s.valid, dtype=bool).tolist(),
           "taxel_ids": [{"board": b, "triangle": t, "taxel": x}
                         for b, t, x in np.asarray(s.taxel_ids).reshape(-1, 3).tolist()]}
    _put(out, "pressure", _floats(s.pressure))
    return out


def touch_json(s: Any) -> dict[str, Any]:
    return _with_arrays(s, {"pads": list(s.pads),
                            "contact": np.asarray(s.contact, dtype=bool).tolist()},
                        du=s.du, dv=s.dv)


def imu_json(s: Any) -> dict[str, Any]:
    quat_xyzw = np.asarray(s.quat, dtype=float).reshape(-1, 4)[:, [1, 2, 3, 0]]  # wxyz -> xyzw
    out = {**_head(s), "segments": list(s.segments), "counter": np.asarray(s.counter).tolist()}
    _put(out, "orientation", _xyz_list(quat_xyzw, "xyzw"))
    _put(out, "acc", _xyz_list(s.acc, "xyz"))
    _put(out, "gyro", _xyz_list(s.gyro, "xyz"))
    return out


def wrench_json(s: Any) -> dict[str, Any]:
    return _with_arrays(s, {"frame_id": str(s.frame)}, force=s.force, torque=s.torque)


def arm_command_json(s: Any) -> dict[str, Any]:
    return _with_arrays(s, {"kind": str(s.kind)}, values=s.values)


def accepted_json(s: Any) -> dict[str, Any]:
    return {**arm_command_json(s), "client": str(s.client), "session": str(s.session)}


def fault_json(s: Any) -> dict[str, Any]:
    return {**_head(s), "error": str(s.error), "message": str(s.message)}


CONVERTERS: dict[str, Callable[[Any], dict[str, Any]]] = {
    "JointState": joint_state_json, "SkinFrame": skin_json, "TouchFrame": touch_json,
    "ImuFrame": imu_json, "WrenchFrame": wrench_json, "ArmCommand": arm_command_json,
    "AcceptedCommand": accepted_json, "Fault": fault_json,
}


def _field_schema(f: Any) -> dict[str, Any]:
    """The JSON schema of one :class:`~tpc_hw.kinds.base.Field` (generic converter)."""
    from tpc_hw.kinds.base import STR

    desc = ", ".join(x for x in (f.unit, f.doc) if x)
    if f.dtype == STR:
        return {**_STR, "description": desc} if f.shape == (1,) else _array(_STR, desc)
    item = _BOOL if f.dtype.kind == "b" else _INT if f.dtype.kind in "iu" else _NUM
    if not f.shape:
        return {**item, "description": desc}
    return _array(item, desc + (" (flattened, row-major)" if len(f.shape) > 1 else ""))


def _field_json(f: Any, value: Any) -> Any:
    """One field's JSON value; None (listed in ``missing``) for a non-finite float."""
    from tpc_hw.kinds.base import STR

    if f.dtype == STR:
        return str(value) if f.shape == (1,) else [str(x) for x in value]
    if f.dtype.kind == "f":
        vals = _floats(value)
        return vals if vals is None or f.shape else vals[0]
    arr = np.asarray(value).ravel()
    vals = arr.astype(bool).tolist() if f.dtype.kind == "b" else arr.astype(int).tolist()
    return vals if f.shape else vals[0]


def kind_converter(type_name: str) -> Callable[[Any], dict[str, Any]] | None:
    """The converter of a kind's sample type that has no hand-written one (a new kind): its
    schema ``tpc_hw.<type>`` is built from the kind's codec fields and added to
    :data:`SCHEMAS`. None when no kind has that sample type."""
    from tpc_hw.kinds import all_kinds

    kind = next((k for k in all_kinds().values() if k.sample_type.__name__ == type_name), None)
    if kind is None:
        return None
    fields = tuple(kind.fields)
    doc = (kind.sample_type.__doc__ or type_name).strip().splitlines()[0]
    SCHEMAS[f"tpc_hw.{type_name}"] = _typed(
        f"tpc_hw.{type_name}", doc, {f.name: _field_schema(f) for f in fields})

    def convert(s: Any) -> dict[str, Any]:
        out = _head(s)
        for f in fields:
            _put(out, f.name, _field_json(f, getattr(s, f.name)))
        return out

    CONVERTERS[type_name] = convert
    return convert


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


def loop_topic(rig: str, event: str, arm: str | None = None) -> str:
    """Topic of a loop stream: ``tpc/<rig>/loop/<event>``, or per arm
    ``tpc/<rig>/loop/<arm>/<event>``."""
    if arm:
        return LOOP_ARM_TOPIC.format(rig=rig, arm=arm, event=event)
    return LOOP_TOPIC.format(rig=rig, event=event)


def _pose_json(pose: Any) -> dict[str, Any]:
    """``foxglove.Pose`` of a 7-D pose ``[x, y, z, qw, qx, qy, qz]``."""
    x, y, z, qw, qx, qy, qz = np.asarray(pose, dtype=float).reshape(7).tolist()
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def pose_in_frame(t_ns: int, pose: Any, frame_id: str = ROOT_FRAME) -> dict[str, Any]:
    """``foxglove.PoseInFrame`` of one 7-D pose (m, wxyz); ValueError if not finite."""
    if not np.isfinite(np.asarray(pose, dtype=float)).all():
        raise ValueError("pose must be finite")
    return {"timestamp": _time_of(t_ns), "frame_id": frame_id, "pose": _pose_json(pose)}


def _rgba(c: tuple[float, ...]) -> dict[str, float]:
    return dict(zip("rgba", (float(v) for v in c), strict=True))


def _entity(t_ns: int, entity_id: str, frame_id: str, **primitives: list[Any]
            ) -> dict[str, Any]:
    """A ``foxglove.SceneEntity`` shown until replaced (every primitive list present)."""
    out: dict[str, Any] = {"timestamp": _time_of(t_ns), "frame_id": frame_id, "id": entity_id,
                           "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
                           "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                 "models"):
        out[kind] = primitives.pop(kind, [])
    if primitives:
        raise ValueError(f"unknown primitives {sorted(primitives)}")
    return out


def scene_update(*entities: dict[str, Any]) -> dict[str, Any]:
    """``foxglove.SceneUpdate`` adding (or replacing, by id) ``entities``."""
    return {"deletions": [], "entities": list(entities)}


def _axes_quat(V: np.ndarray) -> tuple[float, float, float, float]:
    """wxyz of the rotation whose columns are the orthonormal ``V`` (made right-handed)."""
    from scipy.spatial.transform import Rotation

    V = np.array(V, dtype=float)
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    x, y, z, w = Rotation.from_matrix(V).as_quat()
    return float(w), float(x), float(y), float(z)


def scene_envelope(t_ns: int, mean: Any, cov: Any, *, entity_id: str = "envelope",
                   n_sigma: float = 2.0, frame_id: str = ROOT_FRAME) -> dict[str, Any]:
    """The policy's position envelope: the GMR mean positions ``mean`` (N, 3) m as a line and
    at each, the ``n_sigma`` ellipsoid of its covariance ``cov`` (N, 3, 3) m^2 (a sphere
    primitive scaled along the covariance's eigenvectors). ValueError if not finite."""
    mean = np.asarray(mean, dtype=float).reshape(-1, 3)
    cov = np.asarray(cov, dtype=float).reshape(-1, 3, 3)
    if not (np.isfinite(mean).all() and np.isfinite(cov).all()) or len(mean) != len(cov):
        raise ValueError("envelope: mean (N, 3) and cov (N, 3, 3) must be finite")
    spheres = []
    for m, S in zip(mean, cov, strict=True):
        w, V = np.linalg.eigh(0.5 * (S + S.T))
        d = 2.0 * n_sigma * np.sqrt(np.clip(w, 0.0, None))
        spheres.append({"pose": _pose_json(np.r_[m, _axes_quat(V)]),
                        "size": dict(zip("xyz", d.tolist(), strict=True)),
                        "color": _rgba((0.55, 0.75, 1.0, 0.18))})
    line = {"pose": _pose_json(np.r_[0, 0, 0, 1.0, 0, 0, 0]), "type": 0, "thickness": 0.004,
            "scale_invariant": False, "points": [dict(zip("xyz", p, strict=True))
                                                 for p in mean.tolist()],
            "color": _rgba((0.25, 0.5, 1.0, 1.0)), "colors": [], "indices": []}
    return _entity(t_ns, entity_id, frame_id, spheres=spheres, lines=[line])


def scene_region(t_ns: int, goal: Any, tol_xyz: Any, axes: Any = None, *,
                 entity_id: str = "grasp_region", label: str = "",
                 frame_id: str = ROOT_FRAME) -> dict[str, Any]:
    """A grasp region: the box of half-sizes ``tol_xyz`` (3,) m along ``axes`` (3, 3; rows: the
    object's axes in ``frame_id``, default identity) centred on ``goal`` (3+,) m, and a label."""
    g = np.asarray(goal, dtype=float)[:3]
    tol = np.asarray(tol_xyz, dtype=float).reshape(3)
    A = np.eye(3) if axes is None else np.asarray(axes, dtype=float).reshape(3, 3)
    if not (np.isfinite(g).all() and np.isfinite(tol).all() and np.isfinite(A).all()):
        raise ValueError("region: goal, tolerances and axes must be finite")
    pose = np.r_[g, _axes_quat(A.T)]
    cube = {"pose": _pose_json(pose), "size": dict(zip("xyz", (2 * tol).tolist(), strict=True)),
            "color": _rgba((0.2, 0.9, 0.3, 0.3))}
    texts = [{"pose": _pose_json(pose), "billboard": True, "font_size": 14.0,
              "scale_invariant": True, "color": _rgba((1, 1, 1, 1)), "text": label}] if label \
        else []
    return _entity(t_ns, entity_id, frame_id, cubes=[cube], texts=texts)


def scene_arrows(t_ns: int, starts: Any, vectors: Any, *, entity_id: str = "corrections",
                 gain: float = 10.0, frame_id: str = ROOT_FRAME) -> dict[str, Any]:
    """Arrows (the corrections): from each of ``starts`` (N, 3) m along ``vectors`` (N, 3) m,
    drawn ``gain`` times their length (one correction is ~mm); zero vectors are left out."""
    P = np.asarray(starts, dtype=float).reshape(-1, 3)
    D = np.asarray(vectors, dtype=float).reshape(-1, 3) * gain
    arrows = []
    for p, d in zip(P, D, strict=True):
        n = float(np.linalg.norm(d))
        if not (n > 0 and np.isfinite(n) and np.isfinite(p).all()):
            continue
        x = d / n  # the arrow points along its pose's +x
        helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        y = np.cross(helper, x)
        y /= np.linalg.norm(y)
        V = np.column_stack([x, y, np.cross(x, y)])
        arrows.append({"pose": _pose_json(np.r_[p, _axes_quat(V)]), "shaft_length": 0.75 * n,
                       "shaft_diameter": 0.003, "head_length": 0.25 * n,
                       "head_diameter": 0.008, "color": _rgba((0.2, 1.0, 0.4, 1.0))})
    return _entity(t_ns, entity_id, frame_id, arrows=arrows)


def poses_in_frame(t_ns: int, poses: Any, frame_id: str = ROOT_FRAME) -> dict[str, Any]:
    """``foxglove.PosesInFrame`` of 7-D poses (N, 7) ``[x, y, z, qw, qx, qy, qz]`` (m, wxyz) in
    ``frame_id`` (e.g. the GMR mean path of a policy); ValueError on a non-finite pose."""
    arr = np.asarray(poses, dtype=float).reshape(-1, 7)
    if not np.isfinite(arr).all():
        raise ValueError("poses must be finite")
    return {"timestamp": _time_of(t_ns), "frame_id": frame_id,
            "poses": [_pose_json(p) for p in arr]}


# -- arm frames ------------------------------------------------------------------------------------
class ArmFrames:
    """URDF link transforms and hand pose of one iCub arm from its joint positions (rad);
    ``model``: the arm device's robot model (rig key ``model``, :mod:`tpc_hw.robot.models`)."""

    def __init__(self, side: str, model: str | None = None) -> None:
        import pinocchio as pin

        from tpc_hw.robot.kinematics import ArmModel, pose_from_placement, urdf_path
        from tpc_hw.robot.models import DEFAULT_MODEL, robot_model

        self._pin = pin
        self._pose = pose_from_placement
        self.arm = ArmModel(side, robot=robot_model(model or DEFAULT_MODEL).urdf_robot)  # type: ignore[arg-type]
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
        return tf, pose_in_frame(t_ns, self._pose(M.translation, M.rotation))


def _arm_side(names: tuple[str, ...], model: str) -> str | None:
    from tpc_hw.robot.models import robot_model

    rm = robot_model(model)
    for side in ("right", "left"):
        if tuple(names) == rm.joint_names(side):  # type: ignore[arg-type]
            return side
    return None


class FoxgloveStreams:
    """Turn recorded samples into Foxglove-channel messages: ``convert(topic, sample)`` gives
    ``[(topic, schema name, JSON bytes), ...]``; ``take_attachments()`` the files to attach
    (the URDF, once an arm is seen). ``models``: arm device name -> robot model (the rig's
    ``model`` key; an arm not named uses the default model). Not thread-safe (the Recorder
    calls it under its lock)."""

    def __init__(self, max_hz: float = VIEW_HZ, models: dict[str, str | None] | None = None
                 ) -> None:
        if not max_hz >= 0:
            raise ValueError(f"max_hz must be >= 0, got {max_hz!r}")
        self._period_ns = 0 if max_hz == 0 else round(1e9 / max_hz)
        self._last_ns: dict[str, int] = {}
        self._taxels: dict[str, np.ndarray] = {}
        self._arms: dict[str, ArmFrames | None] = {}
        self._attach: list[tuple[str, str, bytes]] = []
        self._attached: set[str] = set()
        self._models = dict(models or {})

    def _arm(self, topic: str, names: tuple[str, ...]) -> ArmFrames | None:
        if topic not in self._arms:
            from tpc_hw.robot.models import DEFAULT_MODEL
            from tpc_hw.transport import keys

            try:
                device = keys.parse_stream_key(topic)[1]
            except ValueError:
                device = ""
            model = self._models.get(device) or DEFAULT_MODEL
            side = _arm_side(names, model)
            arm = ArmFrames(side, model) if side is not None else None
            self._arms[topic] = arm
            if arm is not None and arm.urdf_path not in self._attached:
                self._attached.add(arm.urdf_path)
                with open(arm.urdf_path, "rb") as f:
                    self._attach.append((f"{arm.arm.robot}.urdf", "application/xml", f.read()))
        return self._arms[topic]

    def convert(self, topic: str, sample: Any) -> list[tuple[str, str, bytes]]:
        type_name = type(sample).__name__
        conv = CONVERTERS.get(type_name) or kind_converter(type_name)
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
