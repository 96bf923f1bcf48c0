"""``tpc-hw demo``: the papers' experiments on the embedded all-simulated rig."""

from __future__ import annotations

import argparse
from pathlib import Path


def _run(args: argparse.Namespace) -> int:
    from tpc_hw.sim_backends.lab.demo import run

    run(Path(args.out), quick=args.quick, rig=args.rig)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="reproduce the papers' experiments on the simulated rig and write a report",
        description="Teleoperated demonstrations, tactile refinement, reuse, mirroring and "
        "delta_lambda on the default (all simulated) rig; prints each table beside the paper's "
        "figures and writes tables, plots, datasets and policies to --out.",
    )
    p.add_argument(
        "--quick", action="store_true", help="a reduced variant (one trial, fewer tasks)"
    )
    p.add_argument("--out", default="reports/demo", help="report folder (default: reports/demo)")
    p.add_argument("--rig", default=None, help="rig file (default: the embedded simulated rig)")
    p.set_defaults(func=_run)
