"""Read every lab-log session folder under RAW (default raw/) and write
PROCESSED/experiments.nc: rpm on (moisture, mass, pressure, run, repeat), the
reading times, the pressure reading error and the session details, with the
sha256 of every source file.

The format of a session folder is docs/raw-log-format.md. Bad input stops the
ingest with 'file:line: what is wrong (value)' and exit code 2; nothing is
written and a previous experiments.nc stays as it was. raw/ is only read.
"""

from __future__ import annotations

from . import options

HELP = "read the lab logs in raw/ into processed/experiments.nc"


def add_arguments(p):
    options.add_raw(p, "folder of session folders (default raw/)")
    options.add_processed(p)
    p.add_argument(
        "--expected-repeats",
        type=int,
        default=5,
        metavar="N",
        help="readings a step normally holds; the summary lists other counts (default 5)",
    )


def show(summary) -> None:
    """Print what the ingest read."""
    print("\n".join(summary.lines()))


def run(args) -> int:
    from .. import pipeline

    show(pipeline.ingest(args.raw, args.processed, expected_repeats=args.expected_repeats))
    return 0
