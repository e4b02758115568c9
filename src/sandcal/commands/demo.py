"""Run the whole pipeline on the bundled, reconstructed campaign:
ingest raw/ -> fit -> calibrate (fast preset by default) -> report.

Each step is the same as running its own command; the calibration keeps its
run cache in the processed folder, so an interrupted demo resumes where it
stopped when started again.
"""

from __future__ import annotations

HELP = "run ingest -> fit -> calibrate -> report on the bundled data"


def add_arguments(p):
    p.add_argument(
        "raw", nargs="?", default="raw", help="folder of lab-log sessions (default raw/)"
    )
    p.add_argument("--processed", default="processed", help="output folder (default processed/)")
    p.add_argument(
        "--preset",
        default="fast",
        choices=["smoke", "fast", "report"],
        help="DEM preset for the calibration (default fast)",
    )
    p.add_argument("--points", default="300,400,500", help="pressure points [kPa]")
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="simulations run side by side (default 2: one per core of a 2-core machine)",
    )
    p.add_argument(
        "--simulator",
        default="dem",
        choices=["dem", "standin"],
        help="dem: LAMMPS (default); standin: the analytic stand-in, a quick dry rehearsal",
    )
    p.add_argument("--skip-calibrate", action="store_true", help="stop after fit (no LAMMPS)")


def steps(args) -> list[list[str]]:
    """The command lines the demo runs, in order."""
    out = ["--processed", args.processed]
    plan = [
        ["ingest", args.raw, *out],
        ["fit", *out, "--at", "700"],
    ]
    if not args.skip_calibrate:
        plan.append(
            [
                "calibrate",
                *out,
                "--points",
                args.points,
                "--preset",
                args.preset,
                "--workers",
                str(args.workers),
                "--simulator",
                args.simulator,
            ]
        )
    plan.append(["report", *out])
    return plan


def run(args) -> int:
    from ..cli import main

    for argv in steps(args):
        print(f"\n$ sandcal {' '.join(argv)}", flush=True)
        rc = main(argv)
        if rc != 0:
            print(f"sandcal demo: step 'sandcal {' '.join(argv)}' failed (exit {rc})")
            return rc
    print(f"\nsandcal demo: done; open {args.processed}/report/index.html")
    return 0
