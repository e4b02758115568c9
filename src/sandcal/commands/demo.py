"""Run the whole pipeline on the bundled, reconstructed campaign:
ingest raw/ -> fit -> calibrate (fast preset by default) -> report.

Each step is the same as running its own command; the calibration keeps its
run cache in the processed folder, so an interrupted demo resumes where it
stopped when started again.
"""

from __future__ import annotations

import sys

from . import options

HELP = "run ingest -> fit -> calibrate -> report on the bundled data"


def add_arguments(p):
    options.add_raw(p)
    options.add_processed(p)
    options.add_calibration(
        p,
        workers=2,
        workers_help="simulations run side by side (default 2: one per core of a 2-core machine)",
    )
    p.add_argument("--skip-calibrate", action="store_true", help="stop after fit (no LAMMPS)")


def steps(args) -> list[tuple[str, object]]:
    """The steps of the demo, in order: (the command line it stands for, a call)."""
    from .. import pipeline
    from . import fit, ingest, report

    out = f"--processed {args.processed}"
    plan = [
        (
            f"ingest {args.raw} {out}",
            lambda: ingest.show(pipeline.ingest(args.raw, args.processed)),
        ),
        (
            f"fit {out} --at 700",
            lambda: fit.show(pipeline.fit(args.processed, at=700.0), args.processed),
        ),
    ]
    if not args.skip_calibrate:
        plan.append(
            (
                f"calibrate {out} --points {args.points} --preset {args.preset} "
                f"--workers {args.workers} --simulator {args.simulator}",
                lambda: _calibrate(args),
            )
        )
    plan.append((f"report {out}", lambda: report.show(pipeline.report(args.processed))))
    return plan


def _calibrate(args) -> None:
    from .. import pipeline
    from ..calibrate import summary as summary_text

    out = pipeline.calibrate(
        args.processed,
        args.simulator,
        points=options.floats(args.points, "--points"),
        preset=args.preset,
        workers=args.workers,
    )
    print(summary_text(out.calibration))
    print(f"wrote {out.path} and {out.csv_path}")
    print(f"wrote {len(out.figures)} figures under {out.figures[0].parent}")


def run(args) -> int:
    from ..errors import SandcalError

    for line, step in steps(args):
        print(f"\n$ sandcal {line}", flush=True)
        try:
            step()
        except SandcalError as exc:
            name = line.split()[0]
            print(f"sandcal {name}: error: {exc}", file=sys.stderr)
            print(f"sandcal demo: step 'sandcal {line}' failed (exit {exc.exit_code})")
            return exc.exit_code
    print(f"\nsandcal demo: done; open {args.processed}/report/index.html")
    return 0
