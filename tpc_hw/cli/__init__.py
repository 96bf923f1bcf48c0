"""The ``tpc-hw`` command line.

Each sub-command lives in its own module of this package and exposes
``register(subparsers) -> None``; the module adds its parser and sets ``func`` (called with the
parsed namespace, returns an exit code). :data:`COMMAND_MODULES` lists them in help order.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tpc_hw import __version__
from tpc_hw.errors import TpcHwError

COMMAND_MODULES: tuple[str, ...] = (
    "rig",
    "demo",
    "teach",
    "derive",
    "execute",
    "mirror",
    "serve",
    "record",
    "up",
    "label",
    "calibrate",
    "view",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tpc-hw",
        description="Tactile Policy Correction on the iCub: devices, policies, daemons, tools.",
    )
    parser.add_argument("--version", action="version", version=f"tpc-hw {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"tpc_hw.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except TpcHwError as exc:
        print(f"tpc-hw {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"tpc-hw {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
