"""``tpc-hw execute``: run a policy, take touch corrections, save the adapted policy.

``--record FILE.mcap`` records the session's devices (every sample the loop reads, every arm
command) and the loop's own streams (:class:`~tpc_hw.recording.writer.LoopRecorder`) in one
MCAP file that Foxglove opens; any other name writes the recorded execution (``.npz``)."""

from __future__ import annotations

import argparse
import contextlib
import math
from typing import Any

import numpy as np

from tpc_hw.cli import signals
from tpc_hw.errors import ConfigError
from tpc_hw.view.attach import add_view_argument


def _run(args: argparse.Namespace) -> int:
    from tpc_hw.control.workflow import SwipeSpec, execute
    from tpc_hw.policy.dataset import Dataset
    from tpc_hw.policy.tpc import Policy
    from tpc_hw.store import load_checked
    from tpc_hw.view.attach import viewed_session

    swipes = [SwipeSpec.parse(s) for s in args.swipe]
    policy = load_checked(Policy.load, args.policy, "policy")
    dataset = load_checked(Dataset.load, args.dataset, "dataset") if args.dataset else None
    if dataset is None and (args.out_policy or args.out_dataset):
        print("tpc-hw execute: --out-policy/--out-dataset need --dataset", flush=True)
        return 2
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise ConfigError(f"expected a finite number > 0, got {args.rate!r}", key="--rate")
    mcap = bool(args.record) and str(args.record).endswith(".mcap")
    with contextlib.ExitStack() as stack:
        session, on_loop = stack.enter_context(
            viewed_session(args, args.rig, only=("arm", "touchpads", "ft"), dataset=dataset))
        if mcap:
            on_loop = _record_session(stack, session, args.record, on_loop, dataset)
        print(f"execute: running {args.policy} ({policy.duration_s:g} s)", flush=True)
        try:
            res = execute(
                session,
                policy,
                dataset,
                mode=args.correct,
                side=args.side,
                swipes=swipes,
                pause_while_correcting=args.pause or None,
                rate_hz=args.rate,
                on_loop=on_loop,
            )
        except KeyboardInterrupt as exc:  # SIGINT/SIGTERM: the loop stopped the arm; check it
            signals.report_stop("execute", session, exc)
            raise
    s = res.stats.summary()
    print(
        f"execution: {len(res.taus)} steps, {'completed' if res.completed else res.aborted}; "
        f"{int(res.corrected.sum())} corrected steps, "
        f"final correction {np.round(res.deltas[-1][:3], 4).tolist() if len(res.deltas) else []} m"
    )
    print(
        f"loop: {s['cycles']} cycles at {res.stats.rate_hz:g} Hz, compute p50 "
        f"{s['compute_p50_us']:.0f} us p99 {s['compute_p99_us']:.0f} us, "
        f"missed deadlines {s['missed_deadlines']}, wall {s['wall_s']:.2f} s"
    )
    for h in res.holds:
        print(f"hold: {h.reason}")
    if mcap:
        print(f"wrote {args.record} (devices and loop streams, MCAP)")
    elif args.record:
        res.save(args.record)
        print(f"wrote {args.record} (the recorded execution)")
    if res.note:
        print(res.note)
    if res.policy is not None:
        if args.out_policy:
            res.policy.save(args.out_policy)
            print(
                f"wrote {args.out_policy} ({args.correct}d policy, K = {res.policy.n_components})"
            )
        if args.out_dataset:
            res.dataset.save(args.out_dataset)
            print(f"wrote {args.out_dataset} ({len(res.dataset)} points)")
    return 0 if res.completed else 1


def _record_session(stack: contextlib.ExitStack, session: Any, path: str,
                    on_loop: Any, dataset: Any) -> Any:
    """Record ``session`` and its loop to ``path`` until ``stack`` closes; the new on_loop."""
    from tpc_hw.recording.writer import (
        LoopRecorder,
        Recorder,
        SessionRecorder,
        observers,
        rig_arm_models,
    )

    name = session.rig.meta.name
    rec = stack.enter_context(Recorder(path, metadata={"rig": name},
                                       models=rig_arm_models(session.rig)))
    log_clock = session.clock if session.clock.simulated else None  # else wall time
    SessionRecorder(rec, name, log_clock).attach(session)
    return observers(on_loop,
                     LoopRecorder(rec, name, log_clock=log_clock, dataset=dataset).attach)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "execute",
        help="run a policy with touch corrections; refine or reuse it",
        description="One execution-correction-adaptation cycle (002 Algorithm 1) on a rig. "
        "On simulated touchpads, --swipe scripts the teacher's touch.",
    )
    p.add_argument("--rig", default=None, help="rig file (default: the embedded simulated rig)")
    p.add_argument("--policy", required=True, help="policy file (.npz)")
    p.add_argument("--dataset", default=None, help="the policy's dataset (needed to adapt)")
    p.add_argument("--correct", choices=("refine", "reuse"), default="refine")
    p.add_argument("--out-policy", default=None, help="write the adapted policy here")
    p.add_argument("--out-dataset", default=None, help="write the adapted dataset here")
    p.add_argument("--side", choices=("right", "left"), default=None, help="default: the policy's")
    p.add_argument(
        "--swipe",
        action="append",
        default=[],
        metavar="PAD:DU:DV:START:DUR",
        help="scripted swipe on sim touchpads (px/s, s); repeat for several",
    )
    p.add_argument("--record", default=None,
                   help="record here: FILE.mcap = devices and loop streams (Foxglove opens "
                   "it), else the recorded execution (.npz)")
    p.add_argument("--pause", action="store_true", help="pause the policy while correcting")
    p.add_argument("--rate", type=float, default=None, help="control rate, Hz (default: rig's)")
    add_view_argument(p)
    p.set_defaults(func=_run)
