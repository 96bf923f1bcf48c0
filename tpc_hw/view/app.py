"""The lab view's page: a viser server drawing a :class:`~tpc_hw.view.probe.LiveState`.

One thread (:meth:`LabView._run`) redraws at ``rate_hz`` from the state; viser sends only
what changed over its websocket. Scene (root frame ``root_link``, m): the iCub meshes with the
measured arm joints, the measured hand pose (large axes) and the commanded one (small axes),
the GMR mean path (blue line) with its 2-sigma position envelope (light points), the policy at
the current tau (white sphere), delta (orange arrow from the mean to the target) and every
correction (green arrows, x :data:`ARROW_GAIN`, at the pose where it happened), and the three
IMU segment frames of each IMU set (teleoperation), drawn beside the robot's right arm.
Every arm of the loop is drawn under its own name (``/policy/<arm>/...``), and the grasp region
of the task (green box) when it is known (:meth:`LabView.set_region`,
:mod:`~tpc_hw.view.regions`). Panels: loop health (measured rate, compute p50/p99, late
cycles, holds with their reasons), Pause/Resume/E-stop (the loop's own methods), the skin taxel
map with the classified touch, and the five touchpads; for a recording
(:meth:`LabView.add_timeline`) a time slider instead of the buttons.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
import webbrowser
from typing import Any

import numpy as np

from tpc_hw.errors import ConfigError, DeviceError
from tpc_hw.robot.kinematics import DEFAULT_ROBOT
from tpc_hw.view.maps import taxel_image, touchpad_image
from tpc_hw.view.probe import LiveState, LoopWatch, ObservedDevice, observe_session

log = logging.getLogger("tpc_hw.view")

ARROW_GAIN = 10.0
"""Corrections are drawn this many times their length (one cycle's increment is ~mm)."""

CAMERA_POSITION = (-0.85, 0.05, 0.3)
CAMERA_LOOK_AT = (-0.2, 0.12, -0.02)
"""Initial camera (root frame, m): in front of the robot, slightly to its right."""


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ellipsoid_points(mean: np.ndarray, cov: np.ndarray, n_sigma: float = 2.0) -> np.ndarray:
    """Points (N * 24, 3) on the n-sigma ellipsoids of the positions, three rings each."""
    t = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    rings = np.concatenate(
        [np.column_stack([c, s, 0 * t]), np.column_stack([c, 0 * t, s]),
         np.column_stack([0 * t, c, s])]
    )
    out = []
    for m, S in zip(mean, cov, strict=True):
        w, V = np.linalg.eigh(0.5 * (S + S.T))
        A = V * (n_sigma * np.sqrt(np.clip(w, 0.0, None)))
        out.append(m + rings @ A.T)
    return np.concatenate(out) if out else np.zeros((0, 3))


class LabView(contextlib.AbstractContextManager["LabView"]):
    """The live lab view. ``host`` must be a loopback address unless the caller insists.

    ``port=0`` picks a free loopback port; :attr:`url` is the page. ``robot=False`` leaves the
    iCub meshes out (faster start, for tests of the panels only).
    """

    def __init__(
        self,
        state: LiveState | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        rate_hz: float = 20.0,
        robot: bool = True,
        robot_name: str | None = None,
        title: str = "tpc-hw lab view",
    ) -> None:
        try:
            import viser
        except ImportError as exc:
            raise ConfigError(
                "the lab view needs viser: pip install 'tpc-hw[view]' (./run installs it)"
            ) from exc

        self.state = state or LiveState()
        self.devices: list[ObservedDevice] = []
        self.rate_hz = float(rate_hz)
        port = port or free_loopback_port()
        self.server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        self.host = host
        self.port = int(self.server.get_port())
        self.url = f"http://{host}:{self.port}/"
        self.server.scene.set_up_direction("+z")
        self.server.gui.configure_theme(dark_mode=True, control_width="large",
                                         show_share_button=False)
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_LOOK_AT
        self.server.scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1,
                                   position=(0.0, 0.0, -0.6))
        self._build_gui()
        self._arm_models: dict[str, Any] = {}
        self._hands: dict[str, Any] = {}
        self._loop_drawn: LoopWatch | None = None
        self._arm_handles: dict[str, dict[str, Any]] = {}
        self._n_corr_drawn: dict[str, int] = {}
        self.regions: dict[str, tuple[Any, Any, Any, str] | None] = {}
        self._regions_drawn: dict[str, Any] = {}
        self.timeline: Any = None
        self._skin_version: Any = None
        self._pads_key: Any = None
        self._imu_frames: dict[tuple[str, int], Any] = {}
        self.robot: Any = None
        self.robot_ready = threading.Event()
        self._stop = threading.Event()
        self._draw_robot = robot
        self.robot_name = robot_name or DEFAULT_ROBOT
        """icub-models robot drawn (the arm devices' model once :meth:`attach` has seen them)."""
        self._robot_thread = threading.Thread(
            target=self._load_robot if robot else self.robot_ready.set, daemon=True,
            name="view-robot")
        self._robot_thread.start()
        self._draw_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True, name="view")
        self._thread.start()

    # -- public --------------------------------------------------------------------------------
    def attach(self, session: Any) -> None:
        """Observe every device of an opened RigSession (see :mod:`tpc_hw.view.probe`)."""
        self.devices = observe_session(session, self.state)
        self._arm_models.clear()
        from tpc_hw.robot.models import device_model

        models = {device_model(d._dev).urdf_robot for d in self.devices if d.protocol == "arm"}
        if len(models) > 1:
            log.warning("view: arms of several robot models %s; drawing %s", sorted(models),
                        self.robot_name)
        elif models and models != {self.robot_name} and self._draw_robot:
            self._robot_thread.join()  # reload the meshes of the devices' robot
            if self.robot is not None:
                self.robot.remove()
                self.robot = None
            self.robot_ready.clear()
            self.robot_name = models.pop()
            self._robot_thread = threading.Thread(target=self._load_robot, daemon=True,
                                                  name="view-robot")
            self._robot_thread.start()

    def watch_loop(self, loop: Any) -> LoopWatch:
        """Observe a TpcLoop/TeleopLoop before its ``run`` (pass as the workflow's ``on_loop``)."""
        return self.state.watch_loop(loop)

    def open_browser(self) -> None:
        webbrowser.open(self.url)

    def set_region(self, arm: str, region: tuple[Any, Any, Any, str] | None) -> None:
        """Draw the grasp region ``(goal (3+,) m, tol_xyz (3,) m, axes (3, 3) | None, label)``
        of ``arm``'s task (e.g. :func:`tpc_hw.view.regions.lab_region`), None: none."""
        with self.state.lock:
            self.regions[arm] = region
            self.state.version += 1

    def add_timeline(self, timeline: Any) -> None:
        """A slider over a recording's time (:class:`~tpc_hw.view.timeline.Timeline`): moving
        it replays the recorded streams up to that time into the scene."""
        self.timeline = timeline
        for button in (self.btn_pause, self.btn_resume, self.btn_estop):
            button.visible = False  # a recorded loop is not driven from here
        with self.server.gui.add_folder("Recording", order=-1):
            self.slider = self.server.gui.add_slider(
                "time (s)", min=0.0, max=max(timeline.duration_s, 1e-3), step=0.01,
                initial_value=0.0)
            self.md_time = self.server.gui.add_markdown(timeline.describe())
        self.slider.on_update(lambda _e: self.seek(float(self.slider.value)))
        self.seek(0.0)

    def seek(self, t_s: float) -> None:
        """Show the recording at ``t_s`` s from its start (what the slider does)."""
        tl = self.timeline
        if tl is None:
            raise ValueError("this view shows no recording")
        tl.apply(self.state, t_s)
        self.md_time.content = f"t = **{t_s:.2f}** / {tl.duration_s:.2f} s"
        for arm, region in tl.regions.items():
            self.set_region(arm, region)

    def close(self) -> None:
        """Stop drawing and serving (also the end of a ``with`` block)."""
        self._stop.set()
        self._robot_thread.join(timeout=10.0)  # mesh loading and drawing end before the server
        self._thread.join(timeout=10.0)
        self.server.stop()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- building ------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Loop"):
            self.md_loop = gui.add_markdown("no control loop yet")
            self.btn_pause = gui.add_button("Pause", color="yellow", hint="hold the arm")
            self.btn_resume = gui.add_button("Resume", color="green")
            self.btn_estop = gui.add_button("E-stop", color="red", hint="stop and end the run")
        self.btn_pause.on_click(lambda _e: self.state.pause())
        self.btn_resume.on_click(lambda _e: self.state.resume())
        self.btn_estop.on_click(lambda _e: self.state.estop())
        with gui.add_folder("Skin"):
            self.img_skin = gui.add_image(taxel_image(np.zeros(360), np.ones(360, bool), None),
                                          label="taxel pressure", format="png")
            self.md_skin = gui.add_markdown("no skin")
        with gui.add_folder("Touchpads"):
            self.img_pads = gui.add_image(touchpad_image(None, np.zeros((5, 2))),
                                          label="T0 .. T4", format="png")

    def _load_robot(self) -> None:
        from tpc_hw.view.robot import RobotScene

        try:
            self.robot = RobotScene(self.server.scene, robot=self.robot_name, stop=self._stop)
        except Exception as exc:  # the panels still work without the meshes
            log.warning("view: could not load the iCub model: %s", exc)
        finally:
            self.robot_ready.set()

    # -- drawing -------------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            t0 = time.monotonic()
            for dev in self.devices:
                with contextlib.suppress(DeviceError):  # a failing device: shown as not updating
                    dev.poll()
            try:
                self._draw()
            except Exception:  # never let a drawing bug stop the view or the session
                log.exception("view: drawing failed")
            self._stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def arm_model(self, name: str) -> Any:
        """The kinematics of arm device ``name``: its own robot model and limits
        (:func:`tpc_hw.robot.models.arm_model_for`); a device not seen (a recording) or not
        open: the default model on its side."""
        if name not in self._arm_models:
            from tpc_hw.robot.kinematics import ArmModel
            from tpc_hw.robot.models import arm_model_for

            dev = next((d for d in self.devices if d.name == name and d.protocol == "arm"), None)
            model = None
            if dev is not None:
                try:
                    model = arm_model_for(dev._dev)
                except (ValueError, AttributeError) as exc:
                    log.warning("view: %s: default arm model (%s)", name, exc)
            if model is None:
                model = ArmModel(self.state.arm_sides.get(name, "right"))  # type: ignore[arg-type]
            self._arm_models[name] = model
        return self._arm_models[name]

    def _draw(self) -> None:
        """One frame of the scene; one drawer at a time (the view's thread, or a caller)."""
        with self._draw_lock:
            self._draw_frame()

    def _draw_frame(self) -> None:
        st = self.state
        scene = self.server.scene
        with st.lock:
            joints = dict(st.joints)
            sides = dict(st.arm_sides)
            w = st.loops[-1] if st.loops else None
            skin = st.skin
            touch = st.touch
            motion = st.touch_motion.copy()
            imus = dict(st.imu)
        st.decay_touch(0.85)
        # arms and hands
        for name, q in joints.items():
            side = sides.get(name, "right")
            if self.robot is not None:
                self.robot.set_arm(side, q)
            pose = self.arm_model(name).fk(q)
            h = self._hands.get(name)
            if h is None:
                h = self._hands[name] = scene.add_frame(
                    f"/hand/measured_{name}", axes_length=0.08, axes_radius=0.006)
            h.position, h.wxyz = pose[:3], pose[3:]
        if self.robot is not None and joints:
            self.robot.push()
        # the policy of the current loop, the grasp regions
        if w is not None:
            self._draw_loop(w)
        self._draw_regions()
        # skin
        if skin is not None and self._skin_version is not skin:
            self._skin_version = skin
            self.img_skin.image = taxel_image(skin.pressure, skin.valid, st.skin_layout)
            p = np.nan_to_num(np.asarray(skin.pressure, float)) * np.asarray(skin.valid, bool)
            n_on = int((p > 10).sum())
            self.md_skin.content = f"contact: **{n_on}** taxels, peak {p.max():.0f}/255" + \
                self._touch_class(w)
        pads_key = (None if touch is None else tuple(np.asarray(touch.contact).tolist()),
                    tuple(np.round(motion, 0).ravel().tolist()))
        if pads_key != self._pads_key:  # encode and send the picture only when it changes
            self._pads_key = pads_key
            self.img_pads.image = touchpad_image(
                None if touch is None else touch.contact, motion)
        # IMUs
        for k, (name, fr) in enumerate(sorted(imus.items())):
            quat = np.asarray(fr.quat, dtype=float)
            for i in range(quat.shape[0]):
                if not np.isfinite(quat[i]).all():
                    continue
                key = (name, i)
                f = self._imu_frames.get(key)
                if f is None:
                    seg = fr.segments[i] if i < len(fr.segments) else str(i)
                    f = self._imu_frames[key] = scene.add_frame(
                        f"/imu/{name}/{seg}", axes_length=0.06, axes_radius=0.004,
                        position=(-0.1, 0.5 + 0.2 * k, 0.3 - 0.15 * i))
                    scene.add_label(f"/imu/{name}/{seg}/label", f"{name} {seg}")
                f.wxyz = quat[i] / np.linalg.norm(quat[i])

    def _touch_class(self, w: LoopWatch | None) -> str:
        if w is None:
            return ""
        for src in getattr(w.loop, "sources", ()):
            label = getattr(src, "label", None)
            if isinstance(label, int | np.integer):
                from tpc_hw.tactile.classifier import CLASS_NAMES

                name = CLASS_NAMES[label] if 0 <= label < len(CLASS_NAMES) else "null"
                return f"; classified: **{name}** (class {int(label)})"
        return ""

    def _draw_regions(self) -> None:
        scene = self.server.scene
        with self.state.lock:
            regions = dict(self.regions)
        for arm, region in regions.items():
            if self._regions_drawn.get(arm) is region:
                continue
            self._regions_drawn[arm] = region
            if region is None:
                with contextlib.suppress(KeyError):
                    scene.remove_by_name(f"/region/{arm}")
                continue
            goal, tol, axes, label = region
            A = np.eye(3) if axes is None else np.asarray(axes, dtype=float)
            from tpc_hw.recording.foxglove import _axes_quat

            box = scene.add_box(f"/region/{arm}", (60, 230, 90),
                                tuple(2 * np.asarray(tol, dtype=float)), opacity=0.35,
                                wxyz=_axes_quat(A.T), position=np.asarray(goal, float)[:3])
            scene.add_label(f"/region/{arm}/label", label or "grasp region")
            box.visible = True

    def _draw_arm(self, w: LoopWatch, arm: str, tr: Any) -> None:
        scene = self.server.scene
        hs = self._arm_handles.get(arm)
        if hs is None:
            hs = self._arm_handles[arm] = {}
            if tr.mean_path is not None and tr.cov_path is not None:
                seg = np.stack([tr.mean_path[:-1], tr.mean_path[1:]], axis=1)
                scene.add_line_segments(f"/policy/{arm}/mean", seg, (20, 90, 255),
                                        thickness=0.006)
                env = _ellipsoid_points(tr.mean_path, tr.cov_path)
                scene.add_point_cloud(f"/policy/{arm}/envelope", env, (150, 190, 255),
                                      point_size=0.003, point_shape="circle")
            hs["now"] = scene.add_icosphere(f"/policy/{arm}/now", radius=0.012,
                                            color=(255, 255, 255))
            hs["cmd"] = scene.add_frame(f"/hand/commanded_{arm}", axes_length=0.05,
                                        axes_radius=0.003)
            self._n_corr_drawn[arm] = -1
        with self.state.lock:
            commanded = None if tr.commanded is None else tr.commanded.copy()
            delta = tr.delta.copy()
            corrections = list(tr.corrections)
            tau = w.tau_s
        if tr.mean_path is not None and tr.taus is not None:
            mu = np.array([np.interp(tau, tr.taus, tr.mean_path[:, i]) for i in range(3)])
            hs["now"].position = mu
            if np.linalg.norm(delta[:3]) > 1e-4:
                scene.add_arrows(f"/policy/{arm}/delta", np.array([[mu, mu + delta[:3]]]),
                                 (255, 150, 30), shaft_radius=0.002, head_radius=0.005,
                                 head_length=0.01)
        if commanded is not None:
            hs["cmd"].position, hs["cmd"].wxyz = commanded[:3], commanded[3:]
        if len(corrections) != self._n_corr_drawn[arm]:
            self._n_corr_drawn[arm] = len(corrections)
            if corrections:
                pts = np.array([[p, p + ARROW_GAIN * e] for p, e in corrections[-300:]])
                scene.add_arrows(f"/policy/{arm}/corrections", pts, (60, 220, 90),
                                 shaft_radius=0.0015, head_radius=0.004, head_length=0.008)
            else:  # scrubbed back before the first correction
                with contextlib.suppress(KeyError):
                    scene.remove_by_name(f"/policy/{arm}/corrections")

    def _draw_loop(self, w: LoopWatch) -> None:
        if w is not self._loop_drawn:
            self._loop_drawn = w
            for arm in self._arm_handles:
                with contextlib.suppress(KeyError):
                    self.server.scene.remove_by_name(f"/policy/{arm}")
            self._arm_handles.clear()
        arms = dict(w.arms)
        for arm, tr in arms.items():
            self._draw_arm(w, arm, tr)
        h = w.health()
        holds = h["holds"][-4:]
        state = ("**E-STOP**" if h["estopped"] else "**paused**" if h["paused"] and h["holding"]
                 else f"**hold**: {h['hold_reason']}" if h["holding"]
                 else "ended" if h["ended"] else "running")
        with self.state.lock:
            per_arm = [f"{arm}: delta {np.round(tr.delta[:3] * 1000, 1).tolist()} mm, "
                       f"{len(tr.corrections)} corrections" for arm, tr in arms.items()]
        lines = [
            f"{w.kind} loop on **{', '.join(arms) or w.arm_name}** ({w.side}): {state}",
            *([f"tau {w.tau_s:.2f} / {w.duration_s:.2f} s", *per_arm] if w.kind == "tpc"
              else ["teleoperation"]),
            f"rate {h['rate_hz']:.0f} Hz (target {h['target_rate_hz']:g}), compute p50 "
            f"{h['compute_p50_us']:.0f} us, p99 {h['compute_p99_us']:.0f} us",
            f"late cycles {h['late_cycles']} of {h['cycles']}",
            "holds: " + ("; ".join(holds) if holds else "none"),
        ]
        self.md_loop.content = "  \n".join(lines)


@contextlib.contextmanager
def serve(session: Any = None, **kw: Any) -> Any:
    """A :class:`LabView` on ``session`` for the ``with`` block; closed afterwards."""
    view = LabView(**kw)
    try:
        if session is not None:
            view.attach(session)
        yield view
    finally:
        view.close()
