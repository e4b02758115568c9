"""Read every lab-log session folder under RAW (default raw/) and write
PROCESSED/experiments.nc: rpm on (moisture, mass, pressure, run, repeat), the
reading times, the pressure reading error and the session details, with the
sha256 of every source file.

The format of a session folder is docs/raw-log-format.md. Bad input stops the
ingest with 'file:line: what is wrong (value)' and exit code 2; nothing is
written and a previous experiments.nc stays as it was. raw/ is only read.
"""

from __future__ import annotations

from pathlib import Path

HELP = "read the lab logs in raw/ into processed/experiments.nc"


def add_arguments(p):
    p.add_argument("raw", nargs="?", default="raw", help="folder of session folders (default raw/)")
    p.add_argument("--processed", default="processed", help="output folder (default processed/)")
    p.add_argument(
        "--expected-repeats",
        type=int,
        default=5,
        metavar="N",
        help="readings a step normally holds; the summary lists other counts (default 5)",
    )


def run(args) -> int:
    from ..ingest import ingest_folder

    dest = Path(args.processed) / "experiments.nc"
    command = f"sandcal ingest {args.raw} --processed {args.processed}"
    summary = ingest_folder(args.raw, dest, command=command, expected_repeats=args.expected_repeats)
    print("\n".join(summary.lines()))
    return 0
