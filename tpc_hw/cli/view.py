"""``tpc-hw view``: the lab view in the browser (see :mod:`tpc_hw.view`), of a live rig's
devices, or of a recording (``--recording FILE.mcap``) with a time slider to scrub."""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
import time
from typing import Any

DESCRIPTION = (
    "Serve a web page (loopback only) showing a rig's devices live: the iCub arms in 3D, the "
    "skin taxel map, the touchpads and the IMU frames. A remote rig (the proxies `tpc-hw up "
    "--print-rig` prints) shows the daemons' devices. To see a TPC or teleoperation loop too "
    "(policy, corrections, loop health, pause and e-stop), pass --view to execute, teach or up. "
    "With --recording, show an MCAP recording instead, with a slider over its time."
)
OPTIONS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("--recording", {"default": None, "metavar": "FILE.mcap",
                     "help": "show this recording (a time slider replays it) instead of a rig"}),
    ("--rig", {"default": None, "help": "rig file (default: the embedded simulated rig)"}),
    ("--host", {"default": "127.0.0.1", "help": "loopback address to bind (default)"}),
    ("--port", {"type": int, "default": 0, "help": "port (default: a free one, printed)"}),
    ("--open", {"action": "store_true", "help": "open the page in the browser"}),
    ("--max-s", {"type": float, "default": None, "help": "stop after this many seconds"}),
)


def _source(args: argparse.Namespace, view: Any) -> contextlib.AbstractContextManager[str]:
    """Attach the rig's session (or the recording) to ``view``; what is shown, as text."""
    if args.recording:
        from tpc_hw.view.timeline import Timeline

        tl = Timeline(args.recording)
        view.add_timeline(tl)
        return contextlib.nullcontext(tl.describe())
    return _rig_source(args, view)


@contextlib.contextmanager
def _rig_source(args: argparse.Namespace, view: Any) -> Any:
    from tpc_hw.control.rig_session import RigSession

    with RigSession.open(args.rig) as session:
        view.attach(session)
        yield ", ".join(f"{n} ({getattr(d, 'protocol', '?')})" for n, d in session.devices.items())


def _run(args: argparse.Namespace) -> int:
    from tpc_hw.view.attach import start_view

    view = start_view(host=args.host, port=args.port, open_browser=args.open)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with _source(args, view) as shown:
            print(f"view: showing {shown}; Ctrl-C to stop", flush=True)
            t_end = time.monotonic() + args.max_s if args.max_s is not None else None
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                stop.wait(0.2)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        view.close()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", description=DESCRIPTION,
                       help="lab view in the browser: arm, policy, skin, touchpads, IMUs, loop "
                       "health; live or from a recording")
    for flag, kw in OPTIONS:
        p.add_argument(flag, **kw)
    p.set_defaults(func=_run)
