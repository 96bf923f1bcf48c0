"""The ``tpc-hw`` command line.

Each sub-command lives in its own module of this package and exposes
``register(subparsers) -> None``; the module adds its parser and sets ``func`` (called with the
parsed namespace, returns an exit code). :data:`COMMAND_MODULES` lists them in help order.

Exit codes: 0 done; 1 the run failed (a device error, an aborted execution); 2 bad input (a rig
file, a stored policy/dataset/recording, an argument: :class:`~tpc_hw.errors.ConfigError` or
:class:`~tpc_hw.store.StoreError`), reported as one line naming the file and key, never a
traceback; 128 + N ended by signal N (SIGINT 130, SIGTERM 143) after the arm was stopped
(:mod:`tpc_hw.cli.signals`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tpc_hw import __version__
from tpc_hw.cli import signals
from tpc_hw.errors import ConfigError, TpcHwError
from tpc_hw.store import StoreError

INPUT_ERROR = 2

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
    latch = signals.install()
    try:
        rc = _dispatch(args)
        latch.raising = False  # a signal from here on is only recorded
        return rc if latch.signum is None or rc else 128 + latch.signum
    finally:
        signals.uninstall()


def _dispatch(args: argparse.Namespace) -> int:
    try:
        return int(args.func(args) or 0)
    except (ConfigError, StoreError) as exc:
        print(f"tpc-hw {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return INPUT_ERROR
    except TpcHwError as exc:
        print(f"tpc-hw {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print(f"tpc-hw {args.command}: interrupted ({exc or 'SIGINT'}); stopped", file=sys.stderr)
        return signals.exit_code(exc)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
