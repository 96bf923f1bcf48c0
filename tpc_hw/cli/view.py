"""``tpc-hw view``: the live lab view of a rig in the browser (see :mod:`tpc_hw.view`)."""

from __future__ import annotations

import argparse
import signal
import threading
import time


def _run(args: argparse.Namespace) -> int:
    from tpc_hw.control.rig_session import RigSession
    from tpc_hw.view.attach import start_view

    view = start_view(host=args.host, port=args.port, open_browser=args.open)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with RigSession.open(args.rig) as session:
            view.attach(session)
            names = ", ".join(f"{n} ({getattr(d, 'protocol', '?')})"
                              for n, d in session.devices.items())
            print(f"view: showing {names}; Ctrl-C to stop", flush=True)
            t_end = time.monotonic() + args.max_s if args.max_s else None
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                stop.wait(0.2)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        view.close()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="live lab view in the browser: arm, policy, skin, touchpads, IMUs, loop health",
        description="Serve a web page (loopback only) showing a rig's devices live: the iCub "
        "arms in 3D, the skin taxel map, the touchpads and the IMU frames. A remote rig (the "
        "proxies `tpc-hw up --print-rig` prints) shows the daemons' devices. To see a TPC or "
        "teleoperation loop too (policy, corrections, loop health, pause and e-stop), pass "
        "--view to execute, teach or up.",
    )
    p.add_argument("--rig", default=None, help="rig file (default: the embedded simulated rig)")
    p.add_argument("--host", default="127.0.0.1", help="loopback address to bind (default)")
    p.add_argument("--port", type=int, default=0, help="port (default: a free one, printed)")
    p.add_argument("--open", action="store_true", help="open the page in the browser")
    p.add_argument("--max-s", type=float, default=None, help="stop after this many seconds")
    p.set_defaults(func=_run)
