"""A recording in the lab view: the recorded streams replayed into the same picture, at any time.

:class:`Timeline` reads an MCAP recording of tpc-hw (``tpc-hw record``, ``up --record``,
``execute --record FILE.mcap``) once: the device samples from the exact codec channels
(:class:`~tpc_hw.recording.reader.RecordingReader`), the loop streams (prediction, delta,
correction, hold, timing, path, scene) from their JSON channels. :meth:`Timeline.apply` puts
into a :class:`~tpc_hw.view.probe.LiveState` what was known at ``t`` seconds from the start of
the recording (log time): the newest sample of every device, and one recorded loop
(:class:`~tpc_hw.view.probe.LoopWatch` with ``loop=None``) per arm, its events replayed up to
``t`` through the same :meth:`~tpc_hw.view.probe.LoopWatch.on_event` as a live loop. The view's
slider (:meth:`~tpc_hw.view.app.LabView.add_timeline`) calls it; moving forward replays only the
new events, moving back replays from the start.

The policy's envelope comes from the recorded ``foxglove.SceneUpdate`` (each ellipsoid's size
and orientation give back the position covariance: ``Sigma = R diag((size / 4)^2) R^T`` for
the 2-sigma ellipsoids written by :func:`tpc_hw.recording.foxglove.scene_envelope`), the grasp
region from its ``grasp_region`` entity. Times: s from the first message; loop events keep
their loop-clock stamps.
"""

from __future__ import annotations

import json
import threading
from bisect import bisect_right
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tpc_hw.view.probe import ArmTrace, LiveState, LoopWatch

_PROTOCOLS = {"JointState": "arm", "SkinFrame": "skin", "TouchFrame": "touchpads",
              "ImuFrame": "imu"}
_EVENTS = ("prediction", "delta", "correction", "hold", "timing")


@dataclass
class _Dev:
    """What :meth:`LiveState.on_sample` needs of a device: its protocol and name."""

    protocol: str
    name: str


@dataclass
class _Stream:
    times: list[int] = field(default_factory=list)
    samples: list[Any] = field(default_factory=list)


def _pose(p: dict[str, Any]) -> np.ndarray:
    o = p["orientation"]
    return np.array([p["position"]["x"], p["position"]["y"], p["position"]["z"],
                     o["w"], o["x"], o["y"], o["z"]])


def _rotation(wxyz: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()


class Timeline:
    """One recording, indexed for :meth:`apply` (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        from mcap.reader import make_reader

        from tpc_hw.recording.reader import RecordingReader

        self.path = Path(path)
        self.streams: dict[str, _Stream] = {}  # device name -> its samples by log time
        self.events: list[tuple[int, str, str, dict[str, Any]]] = []  # (log ns, event, arm, msg)
        self.paths: dict[str, np.ndarray] = {}  # arm -> GMR mean poses (N, 7)
        self.covs: dict[str, np.ndarray] = {}  # arm -> position covariances (N, 3, 3)
        self.regions: dict[str, tuple[Any, Any, Any, str]] = {}
        for m in RecordingReader(self.path).messages():
            parts = m.topic.split("/")
            proto = _PROTOCOLS.get(type(m.message).__name__)
            if len(parts) == 4 and parts[3] == "state" and proto is not None:
                st = self.streams.setdefault(parts[2], _Stream())
                st.times.append(m.log_time_ns)
                st.samples.append(m.message)
        with open(self.path, "rb") as f:
            for _, ch, msg in make_reader(f).iter_messages():
                parts = ch.topic.split("/")
                if len(parts) < 4 or parts[2] != "loop":
                    continue
                arm, event = (parts[3], parts[4]) if len(parts) == 5 else ("", parts[3])
                obj = json.loads(msg.data)
                if event in _EVENTS:
                    self.events.append((msg.log_time, event, arm, obj))
                elif event == "path":
                    self.paths[arm] = np.array([_pose(p) for p in obj["poses"]])
                elif event == "scene":
                    self._scene(arm, obj)
        self.events.sort(key=lambda e: e[0])
        starts = [s.times[0] for s in self.streams.values() if s.times]
        ends = [s.times[-1] for s in self.streams.values() if s.times]
        if self.events:
            starts.append(self.events[0][0])
            ends.append(self.events[-1][0])
        if not starts:
            raise ValueError(f"{self.path}: no device samples or loop streams to show")
        self.t0_ns, self.t1_ns = min(starts), max(ends)
        self.arms = sorted({e[2] for e in self.events if e[2]} | set(self.paths))
        self._lock = threading.Lock()
        self._cursor = 0
        self._watch: LoopWatch | None = None
        self._state: LiveState | None = None

    def _scene(self, arm: str, obj: dict[str, Any]) -> None:
        for ent in obj.get("entities", []):
            if ent["id"] == "envelope" and ent["spheres"]:
                covs = []
                for sp in ent["spheres"]:
                    R = _rotation(_pose(sp["pose"])[3:])
                    d = np.array([sp["size"][k] for k in "xyz"]) / 4.0  # 2-sigma diameters
                    covs.append(R @ np.diag(d**2) @ R.T)
                self.covs[arm] = np.array(covs)
            elif ent["id"] == "grasp_region" and ent["cubes"]:
                c = ent["cubes"][0]
                pose = _pose(c["pose"])
                tol = np.array([c["size"][k] for k in "xyz"]) / 2.0
                label = ent["texts"][0]["text"] if ent["texts"] else ""
                self.regions[arm] = (pose[:3], tol, _rotation(pose[3:]).T, label)

    @property
    def duration_s(self) -> float:
        return (self.t1_ns - self.t0_ns) * 1e-9

    def describe(self) -> str:
        n = sum(len(s.times) for s in self.streams.values())
        return (f"{self.path.name}: {self.duration_s:.2f} s, devices "
                f"{', '.join(sorted(self.streams)) or 'none'} ({n} samples), "
                f"{len(self.events)} loop messages")

    def _new_watch(self, state: LiveState) -> LoopWatch:
        arms = self.arms or [""]
        first = arms[0]
        side = state.arm_sides.get(first, "left" if first.startswith("left") else "right")
        timing = [e[3]["rate_hz"] for e in self.events if e[1] == "timing" and "rate_hz" in e[3]]
        w = LoopWatch(loop=None, kind="tpc", side=side, arm_name=first,
                      rate_hz=float(np.median(timing)) if timing else float("nan"))
        for arm in self.arms:
            tr = ArmTrace(state.arm_sides.get(arm, "left" if arm.startswith("left") else "right"))
            path = self.paths.get(arm)
            if path is not None and len(path) >= 2:
                tr.mean_path = path[:, :3].copy()
                tr.cov_path = self.covs.get(arm)
                if tr.cov_path is not None and len(tr.cov_path) != len(path):
                    tr.cov_path = None
                taus = [e[3]["tau"] for e in self.events if e[1] == "prediction" and e[2] == arm]
                tr.duration_s = max(taus) if taus else 0.0
                tr.taus = np.linspace(0.0, tr.duration_s, len(path))
            w.arms[arm] = tr
            w.duration_s = max(w.duration_s, tr.duration_s)
        w.ended = True
        state.add_watch(w)
        return w

    def apply(self, state: LiveState, t_s: float) -> None:
        """Show in ``state`` the recording at ``t_s`` s from its start (clamped)."""
        t_ns = self.t0_ns + round(min(max(t_s, 0.0), self.duration_s) * 1e9)
        with self._lock:
            for name, st in self.streams.items():
                i = bisect_right(st.times, t_ns) - 1
                if i < 0:
                    continue
                sample = st.samples[i]
                proto = _PROTOCOLS[type(sample).__name__]
                if proto == "arm":
                    names = tuple(sample.names)
                    state.arm_sides[name] = "left" if names and names[0].startswith("l_") \
                        else "right"
                with state.lock:
                    if proto == "touchpads":
                        state.touch_motion[:] = 0.0
                    state.on_sample(_Dev(proto, name), sample)  # type: ignore[arg-type]
            if not self.events and not self.paths:
                return  # devices only (e.g. ``tpc-hw record`` of daemons without a loop)
            w = self._watch
            if w is None or self._state is not state or (
                    self._cursor > 0 and self.events[self._cursor - 1][0] > t_ns):
                w = self._watch = self._new_watch(state)
                self._state = state
                self._cursor = 0
            while self._cursor < len(self.events) and self.events[self._cursor][0] <= t_ns:
                _, event, arm, obj = self.events[self._cursor]
                self._cursor += 1
                self._replay(state, w, event, arm, obj)

    def _replay(self, state: LiveState, w: LoopWatch, event: str, arm: str,
                obj: dict[str, Any]) -> None:
        t = obj["timestamp"]["sec"] * 1_000_000_000 + obj["timestamp"]["nsec"]
        rec = w.recorded
        if event == "timing":
            rec["rate_hz"] = obj.get("rate_hz", float("nan"))
            rec["compute_p50_us"] = obj.get("compute_p50_ms", float("nan")) * 1e3
            rec["compute_p99_us"] = obj.get("compute_p99_ms", float("nan")) * 1e3
            rec["late_cycles"] = int(obj["missed_deadlines"])
        elif event == "hold":
            if obj["released"]:
                rec["hold_reason"] = None
            else:
                rec["hold_reason"] = obj["reason"]
                rec.setdefault("holds", []).append(obj["reason"])
        else:
            fields = {k: np.asarray(v, dtype=float) if isinstance(v, list) else v
                      for k, v in obj.items() if k not in ("timestamp", "missing")}
            if event == "correction" and "delta_eps" not in fields:
                return
            if event == "prediction" and "target" not in fields:
                return
            if event == "delta" and "delta" not in fields:
                return
            w.on_event(state, event, t, arm, fields)
