"""``tpc-hw demo``: the papers' experiments on the embedded all-simulated rig."""

from __future__ import annotations

import argparse
import contextlib
import gc
import sys
from pathlib import Path


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"seeds must be integers like 0,1,2: {text!r}") from exc
    if len(seeds) < 1 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"give distinct seeds like 0,1,2: {text!r}")
    return seeds


def _run(args: argparse.Namespace) -> int:
    if args.readme_table is not None:
        from tpc_hw.sim_backends.lab.readme import readme_table

        sys.stdout.write(readme_table(Path(args.readme_table)))
        return 0
    from tpc_hw.sim_backends.lab.demo import run

    with contextlib.ExitStack() as stack:
        on_lab = None
        if args.view:  # one process, every unit's lab shown (fast-forwarded: simulated clock)
            from tpc_hw.view.attach import lab_watcher, start_view

            view = start_view()
            stack.callback(view.close)
            on_lab = lab_watcher(view)
        run(
            Path(args.out),
            quick=args.quick,
            rig=args.rig,
            workers=args.workers,
            seeds=args.seeds,
            sensitivity=args.sensitivity,
            on_lab=on_lab,
        )
    # the process ends now and everything is written: spare the cyclic collector its last
    # pass over the run's objects at interpreter exit (about 0.6 s)
    gc.freeze()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="reproduce the papers' experiments on the simulated rig and write a report",
        description="Teleoperated demonstrations, tactile refinement, reuse, mirroring and "
        "delta_lambda on the default (all simulated) rig, over several teacher seeds; prints "
        "each table (mean ± sd [95 % bootstrap interval]) beside the paper's figures, tests the "
        "papers' findings on the intervals and writes tables, plots, datasets and policies to "
        "--out.",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a reduced variant (3 seeds, ball and cylinder for (a), no (d)/(e), no sensitivity)",
    )
    p.add_argument("--out", default="reports/demo", help="report folder (default: reports/demo)")
    p.add_argument("--rig", default=None, help="rig file (default: the embedded simulated rig)")
    p.add_argument(
        "--seeds",
        type=_seeds,
        default=None,
        help="teacher seeds, e.g. 0,1,2 (default: 0-4, quick 0-2)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="processes running the experiments' units (one seed's experiment each): this one "
        "and N-1 spawned workers (2)",
    )
    p.add_argument(
        "--sensitivity",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="re-run the findings with each teacher assumption switched (default: on for the "
        "full variant, off for --quick)",
    )
    p.add_argument(
        "--readme-table",
        metavar="REPORT_DIR",
        default=None,
        help="print the README's results block generated from a report folder, and exit",
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="show every experiment in the browser (tpc-hw view; one process, fast-forwarded)",
    )
    p.set_defaults(func=_run)
