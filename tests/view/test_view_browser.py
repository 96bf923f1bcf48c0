"""The lab view in a real browser: headless Chromium (Debian's ``chromium``) driven by
playwright loads the page during a simulated TPC execution.

Checks: the 3-D canvas draws the arm (pixels change where the arm is when the arm meshes are
hidden), the taxel map changes when the simulated skin is touched, and pressing Pause in the
page holds the loop with the pause as its reason (E-stop then ends the execution). The
screenshots stay in the test's output folder. Every wait is bounded; none is a timing assert.
"""

from __future__ import annotations

import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tpc_hw.clock import MonotonicClock
from tpc_hw.config import load_rig
from tpc_hw.control import workflow
from tpc_hw.control.rig_session import RigSession
from tpc_hw.policy import tpc
from tpc_hw.policy.dataset import Dataset

INSTALL = "apt-get install -y chromium"
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]
WAIT_S = 120.0  # upper bound of every wait (software WebGL on a loaded 2-core machine is slow)
RIG_EXTRA = """
[control.loop]
rate_hz = 50.0
max_pause_s = 600.0
hold_timeout_s = 600.0
settle_s = 60.0
"""


@pytest.fixture(scope="module")
def chromium() -> str:
    """Checked before the policy is taught: a missing browser fails at once."""
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.fail(f"headless Chromium not found: install it with `{INSTALL}`", pytrace=False)
    return path


def wait_for(cond: Callable[[], bool], what: str, timeout_s: float = WAIT_S,
             diag: Callable[[], str] = str) -> None:
    t_end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > t_end:
            raise AssertionError(f"gave up after {timeout_s:g} s waiting for {what} {diag()}")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def policy_and_rig(tmp_path_factory):
    """A policy taught on the embedded rig (simulated clock, fast) and a rig for the run."""
    rig_dir = tmp_path_factory.mktemp("rig")
    with RigSession.open(None, only=("right_arm", "imu")) as s:
        res = workflow.teach(s, n_demos=2, duration_s=20.0, rest_s=0.5, on_event=lambda m: None)
    ds = Dataset.from_demonstrations([r.demonstration for r in res], n_points=60)
    pol = tpc.derive(ds, k_range=range(2, 4))
    from importlib import resources

    text = resources.files("tpc_hw").joinpath("rigs/default.toml").read_text()
    rig_path = rig_dir / "viewed.toml"
    rig_path.write_text(text + RIG_EXTRA)
    return pol, ds, load_rig(rig_path)


def open_page(pw, profile: str, exe: str, url: str):
    """(browser context, page) of headless Chromium on ``url``, its 3-D canvas up."""
    ctx = pw.chromium.launch_persistent_context(
        profile, executable_path=exe, args=FLAGS, headless=True,
        viewport={"width": 960, "height": 600})
    try:
        page = ctx.new_page()
        page.goto(url, timeout=WAIT_S * 1000)
        page.wait_for_selector("canvas", timeout=WAIT_S * 1000)
    except Exception:
        ctx.close()
        raise
    return ctx, page


def _shot(page, path: Path, **kw) -> np.ndarray:
    from PIL import Image

    page.screenshot(path=str(path), timeout=WAIT_S * 1000, **kw)
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)


def test_view_in_chromium_shows_arm_and_touch_and_pauses_the_loop(chromium, policy_and_rig,
                                                                   tmp_path):
    exe = chromium
    from playwright.sync_api import sync_playwright

    from tpc_hw.view.app import LabView

    pol, ds, rig = policy_and_rig
    view = LabView()
    assert view.host == "127.0.0.1"
    assert view.robot_ready.wait(WAIT_S) and view.robot is not None, "iCub meshes not loaded"
    out: dict[str, object] = {}
    profile = tempfile.mkdtemp(prefix="tpc-view-chromium-")
    try:
        with (
            RigSession.open(rig, only=("right_arm", "touchpads", "skin"),
                            clock=MonotonicClock()) as session,
            sync_playwright() as pw,
        ):
            view.attach(session)
            skin = session.first("skin")
            ctx, page = open_page(pw, profile, exe, view.url)
            try:
                run = threading.Thread(target=lambda: out.setdefault("res", workflow.execute(
                    session, pol, ds, on_loop=view.watch_loop)), daemon=True)
                run.start()
                wait_for(lambda: (w := view.state.current()) is not None and w.cycles > 20,
                         "the loop to run")
                loop = view.state.current().loop

                # pause from the page: the loop holds with the pause as its reason
                page.get_by_role("button", name="Pause").click(timeout=WAIT_S * 1000)
                wait_for(lambda: loop.safety.holding
                         and str(loop.safety.hold_reason).startswith("paused"),
                         "the loop to hold after Pause", diag=lambda: (
                             f"view paused {view.state.current().paused}, loop paused "
                             f"{loop._paused.is_set()}, hold {loop.safety.hold_reason!r}, "
                             f"run alive {run.is_alive()}, result {out.get('res')}"))
                assert "operator pause (view)" in str(loop.safety.hold_reason)
                held_q = session.arm("right").read().q.copy()

                # the arm in the 3-D canvas: hide the arm meshes, the pixels there change
                canvas = page.locator("canvas").first
                wait_for(lambda: "paused" in page.content(), "the page to say paused")
                with_arm = _shot(page, tmp_path / "view_paused.png")
                for part in view.robot.parts:
                    if part.moves:
                        part.handle.visible = False
                time.sleep(1.0)
                without_arm = _shot(page, tmp_path / "view_arm_hidden.png")
                for part in view.robot.parts:
                    if part.moves:
                        part.handle.visible = True
                box = canvas.bounding_box()
                diff = np.abs(with_arm - without_arm).sum(axis=2) > 40
                ys, xs = np.nonzero(diff)
                assert xs.size > 2000, f"only {xs.size} pixels show the arm"
                # where the arm is: the right hand projected through the page's own camera
                hand = view.arm_model("right_arm").fk(held_q)[:3]
                hx, hy = project(view, hand)
                hx, hy = hx * box["width"] + box["x"], hy * box["height"] + box["y"]
                near = (np.abs(xs - hx) < 80) & (np.abs(ys - hy) < 80)
                assert near.sum() > 50, f"no arm pixels near the hand at ({hx:.0f}, {hy:.0f})"

                # a simulated touch changes the taxel map
                img = page.get_by_text("taxel pressure", exact=True).locator(
                    "xpath=following::img[1]")
                img.scroll_into_view_if_needed(timeout=WAIT_S * 1000)
                before = _shot(img, tmp_path / "taxels_before.png")
                skin.press((-0.05, 0.0, 0.04), 4.0, 0.012, 30.0)
                wait_for(lambda: "contact: **0**" not in view.md_skin.content,
                         "the view to see the touch")
                changed = [0]

                def taxels_changed() -> bool:
                    after = _shot(img, tmp_path / "taxels_touched.png")
                    changed[0] = int((np.abs(after - before).sum(axis=2) > 60).sum())
                    return changed[0] > 30

                wait_for(taxels_changed, "the taxel map to change on a touch",
                         diag=lambda: f"({changed[0]} pixels changed)")

                # e-stop from the page ends the run
                page.get_by_role("button", name="E-stop").click(timeout=WAIT_S * 1000)
                run.join(WAIT_S)
                assert not run.is_alive(), "execution still running after E-stop"
            finally:
                ctx.close()
    finally:
        view.close()
        shutil.rmtree(profile, ignore_errors=True)
    res = out["res"]
    assert res.aborted is not None and "e-stop (view)" in res.aborted
    assert any(h.reason.startswith("paused: operator pause (view)") for h in res.holds)


def project(view, p: np.ndarray) -> tuple[float, float]:
    """Normalised screen position (0..1, y down) of a root-frame point through the camera the
    browser reports to the server (OpenCV convention: +z looks, +y down; fov vertical)."""
    from scipy.spatial.transform import Rotation

    clients = list(view.server.get_clients().values())
    assert clients, "the page is not connected"
    cam = clients[0].camera
    w, x, y, z = cam.wxyz
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    pc = R.T @ (np.asarray(p, float) - np.asarray(cam.position, float))
    assert pc[2] > 0, "the hand is behind the camera"
    t = np.tan(cam.fov / 2)
    return 0.5 + pc[0] / pc[2] / (2 * t * cam.aspect), 0.5 + pc[1] / pc[2] / (2 * t)


def test_a_recording_in_chromium_is_scrubbed_with_the_time_slider(chromium, tmp_path):
    """The recording's slider in the page drives the server-side replay: End shows the end of
    the run (every correction), Home its start (none)."""
    from playwright.sync_api import sync_playwright

    from tests.view.helpers import taught_policy
    from tpc_hw.recording.writer import LoopRecorder, Recorder, SessionRecorder
    from tpc_hw.view.app import LabView
    from tpc_hw.view.probe import LiveState
    from tpc_hw.view.timeline import Timeline

    pol, ds = taught_policy("right", task="ball")
    path = tmp_path / "run.mcap"
    with RigSession.open(None, only=("right_arm", "touchpads")) as s, Recorder(path) as rec:
        SessionRecorder(rec, "lab", s.clock).attach(s)
        hook = LoopRecorder(rec, "lab", dataset=ds, log_clock=s.clock).attach
        swipes = [workflow.SwipeSpec(0, 0.0, -300.0, 0.5, 0.4)]
        res = workflow.execute(s, pol, ds, swipes=swipes, on_loop=hook)
    assert res.completed and res.corrected.any()
    tl = Timeline(path)
    end = LiveState()
    tl.apply(end, tl.duration_s)
    n_end = len(end.current().corrections)
    assert n_end > 0
    view = LabView()
    profile = tempfile.mkdtemp(prefix="tpc-view-chromium-")
    try:
        assert view.robot_ready.wait(WAIT_S) and view.robot is not None
        view.add_timeline(Timeline(path))
        with sync_playwright() as pw:
            ctx, page = open_page(pw, profile, chromium, view.url)
            try:
                slider = page.get_by_role("slider").first
                slider.wait_for(timeout=WAIT_S * 1000)
                assert len(view.state.current().corrections) == 0  # at t = 0
                slider.focus(timeout=WAIT_S * 1000)
                page.keyboard.press("End")
                wait_for(lambda: len(view.state.current().corrections) == n_end,
                         "the slider's End to show every correction",
                         diag=lambda: f"(slider {view.slider.value})")
                assert view.slider.value == pytest.approx(view.timeline.duration_s, abs=0.01)
                np.testing.assert_allclose(view.state.current().delta, res.deltas[-1],
                                           atol=1e-12)
                time.sleep(1.0)  # a frame with the end state drawn
                _shot(page, tmp_path / "view_recording.png")
                page.keyboard.press("Home")
                wait_for(lambda: len(view.state.current().corrections) == 0,
                         "the slider's Home to go back to the start")
            finally:
                ctx.close()
    finally:
        view.close()
        shutil.rmtree(profile, ignore_errors=True)
