"""The ``sandcal`` command. Thin: it parses arguments and calls one function per
command. Exit codes: 0 success, 1 failed work, 2 bad usage or bad input,
130 interrupted (the work is resumable: run the same command again)."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from . import __version__
from .commands import COMMANDS
from .errors import SandcalError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sandcal",
        description="Calibrate a DEM + rigid-body impeller model against lab rpm data.",
    )
    parser.add_argument("--version", action="version", version=f"sandcal {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        mod = importlib.import_module(f"sandcal.commands.{name}")
        p = sub.add_parser(name, help=mod.HELP, description=mod.__doc__)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except SandcalError as exc:
        print(f"sandcal {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        detail = f" ({exc})" if str(exc) else ""
        print(
            f"\nsandcal {args.command}: interrupted{detail}; finished work is kept, "
            "run the same command again to resume",
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
