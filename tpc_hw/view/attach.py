"""``--view`` for the session commands (execute, teach, up): one flag, one context manager.

::

    add_view_argument(parser)
    with viewed_session(args, rig, only=("arm", "touchpads")) as (session, on_loop):
        execute(session, policy, ..., on_loop=on_loop)

Without ``--view`` this is ``RigSession.open`` and ``on_loop`` is None. With it, a
:class:`~tpc_hw.view.app.LabView` observes the session's devices and every loop the workflow
builds; a rig on the simulated clock is opened on the monotonic clock instead, so the run
happens in real time and can be watched (the simulated devices run on either clock). The page
address is printed; the browser is opened where there is a display. After the session closes
(arms stopped), an interactive terminal keeps the page up until Enter.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from tpc_hw.errors import ConfigError

ROBOT_LOAD_TIMEOUT_S = 60.0


def add_view_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--view",
        action="store_true",
        help="show the session live in the browser (tpc-hw view; real time on a sim rig)",
    )


def check_loopback(host: str) -> str:
    """``host`` if it is a loopback address (or ``localhost``), else ConfigError."""
    if host == "localhost":
        return host
    try:
        if ipaddress.ip_address(host).is_loopback:
            return host
    except ValueError:
        pass
    raise ConfigError(f"view: host {host!r} is not a loopback address (use 127.0.0.1)")


def has_display() -> bool:
    return sys.platform in ("darwin", "win32") or bool(
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


def start_view(*, host: str = "127.0.0.1", port: int = 0, open_browser: bool = True) -> Any:
    """A running :class:`~tpc_hw.view.app.LabView`, its address printed."""
    from tpc_hw.view.app import LabView

    view = LabView(host=check_loopback(host), port=port)
    print(f"view: {view.url}", flush=True)
    if open_browser and has_display():
        view.open_browser()
    elif open_browser:
        print("view: no display here; open the address above in a browser", flush=True)
    return view


def _watching(view: Any, dataset: Any) -> Callable[[Any], Any]:
    """The ``on_loop`` of a viewed session: the loop watched, its task's regions drawn."""
    from tpc_hw.view.regions import loop_regions

    def on_loop(loop: Any) -> Any:
        for arm, region in loop_regions(loop, dataset).items():
            view.set_region(arm, region)
        return view.watch_loop(loop)

    return on_loop


def lab_watcher(view: Any) -> Callable[[Any], None]:
    """The ``on_lab`` of ``tpc-hw demo --view``: each unit's simulated lab shown in ``view``,
    every loop watched, and an execution's grasp region drawn on its arm. The lab runs on its
    simulated clock, so the page shows the experiments fast-forwarded."""
    from tpc_hw.view.regions import task_regions

    def on_loop(loop: Any, task: str | None) -> None:
        regions = task_regions(loop, task)
        for lane in getattr(loop, "lanes", ()):  # the previous execution's region goes
            view.set_region(str(lane.name), regions.get(str(lane.name)))
        view.watch_loop(loop)

    def on_lab(lab: Any) -> None:
        view.attach(lab.session)
        view.robot_ready.wait(ROBOT_LOAD_TIMEOUT_S)
        lab.on_loop = on_loop

    return on_lab


@contextlib.contextmanager
def viewed_session(
    args: argparse.Namespace, rig: Any, *, only: Iterable[str] | None = None,
    dataset: Any = None,
) -> Iterator[tuple[Any, Callable[[Any], Any] | None]]:
    """``(session, on_loop)`` for the ``with`` block; see the module docstring. With
    ``dataset``, the view draws the grasp region of its task if that is a simulated lab task
    (:mod:`tpc_hw.view.regions`)."""
    from tpc_hw.control.rig_session import RigSession

    if not getattr(args, "view", False):
        with RigSession.open(rig, only=only) as session:
            yield session, None
        return
    from tpc_hw.clock import MonotonicClock
    from tpc_hw.config import Rig, load_rig

    rig = rig if isinstance(rig, Rig) else load_rig(rig)
    clock = None
    if rig.meta.clock == "sim":
        clock = MonotonicClock()
        print("view: the simulated rig runs in real time while viewed", flush=True)
    view = start_view()
    try:
        with RigSession.open(rig, only=only, clock=clock) as session:
            view.attach(session)
            view.robot_ready.wait(ROBOT_LOAD_TIMEOUT_S)  # meshes loaded before the loop runs
            yield session, _watching(view, dataset)
        if sys.stdin is not None and sys.stdin.isatty():
            with contextlib.suppress(EOFError, KeyboardInterrupt):
                input("view: session over; press Enter to close the view ")
    finally:
        view.close()
