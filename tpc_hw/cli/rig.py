"""``tpc-hw rig``: validate and show rig files, list backends."""

from __future__ import annotations

import argparse
from importlib import resources

from tpc_hw.config import load_rig
from tpc_hw.registry import backend_names


def _check(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    print(f"{rig.source}: rig {rig.meta.name!r}, clock {rig.meta.clock}, seed {rig.meta.seed}")
    for name, spec in rig.devices.items():
        print(f"  {name:<12} {spec.protocol:<10} {spec.backend}")
    print("OK")
    return 0


def _show(args: argparse.Namespace) -> int:
    print(resources.files("tpc_hw").joinpath("rigs/default.toml").read_text(), end="")
    return 0


def _backends(args: argparse.Namespace) -> int:
    for name, target in sorted(backend_names().items()):
        print(f"{name:<18} {target}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="validate or show rig files, list backends")
    rsub = p.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    c = rsub.add_parser("check", help="validate a rig file (default: the embedded rig)")
    c.add_argument("rig", nargs="?", default="default", help="rig TOML file, or 'default'")
    c.set_defaults(func=_check)
    s = rsub.add_parser("show", help="print the embedded default rig")
    s.set_defaults(func=_show)
    b = rsub.add_parser("backends", help="list the registered backends")
    b.set_defaults(func=_backends)
