"""``tpc-hw teach``: teleoperate the robot with the IMUs and record demonstrations as a dataset."""

from __future__ import annotations

import argparse
from pathlib import Path

from tpc_hw.cli import signals
from tpc_hw.view.attach import add_view_argument


def _run(args: argparse.Namespace) -> int:
    from tpc_hw.control.workflow import teach
    from tpc_hw.policy.dataset import Dataset, Source
    from tpc_hw.store import load_checked
    from tpc_hw.view.attach import viewed_session

    out = Path(args.out)
    if out.exists() and not args.append:
        print(f"tpc-hw teach: {out} exists; pass --append to add to it", flush=True)
        return 1
    with viewed_session(args, args.rig, only=("arm", "imu")) as (session, on_loop):
        try:
            results = teach(
                session,
                side=args.side,
                n_demos=args.demos,
                duration_s=args.duration,
                rest_s=args.rest,
                seed=args.seed,
                npose_wait_s=args.npose_wait,
                on_event=lambda m: print(m, flush=True),
                on_loop=on_loop,
            )
        except KeyboardInterrupt as exc:  # SIGINT/SIGTERM: the loop stopped the arm; check it
            signals.report_stop("teach", session, exc)
            raise
    demos = [r.demonstration for r in results if len(r.demonstration) >= 2]
    if not demos:
        print("tpc-hw teach: no demonstration recorded", flush=True)
        return 1
    source = Source(teacher=args.teacher, technique="teleoperation", task=args.task)
    new = Dataset.from_demonstrations(demos, n_points=args.n_points, source=source, arm=args.side)
    if out.exists():
        new = load_checked(Dataset.load, out, "dataset").append(new)
    new.save(out)
    for i, r in enumerate(results):
        status = "ok" if r.completed else f"stopped: {r.aborted}"
        print(f"demonstration {i + 1}: {len(r.demonstration)} rows, {status}")
    print(f"wrote {out}: {new.n_executions} executions, {len(new)} points")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "teach",
        help="teleoperate (IMUs) and record demonstrations into a dataset file",
        description="N-pose calibration, then each demonstration: rest pose, then record the "
        "hand pose while the robot arm follows the teacher's arm. On a simulated IMU the "
        "teacher is scripted (a reaching motion).",
    )
    p.add_argument("--rig", default=None, help="rig file (default: the embedded simulated rig)")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    p.add_argument("--append", action="store_true", help="add to an existing dataset file")
    p.add_argument("--demos", type=int, default=4, help="number of demonstrations (default 4)")
    p.add_argument("--duration", type=float, default=4.0, help="seconds per demonstration")
    p.add_argument("--rest", type=float, default=1.0, help="seconds at the rest pose before each")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--n-points", type=int, default=200, help="points per demonstration")
    p.add_argument("--teacher", default="unknown", help="source label: who teaches")
    p.add_argument("--task", default="unknown", help="source label: which task")
    p.add_argument("--seed", type=int, default=0, help="variation of the scripted teacher")
    p.add_argument(
        "--npose-wait",
        type=float,
        default=3.0,
        help="seconds to get into the N-pose before calibrating (real IMUs only)",
    )
    add_view_argument(p)
    p.set_defaults(func=_run)
