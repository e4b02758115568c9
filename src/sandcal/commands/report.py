"""Write processed/report/index.html: one self-contained page with the campaign,
the trendlines and R², the initial-state baselines, the Table 4-style table,
the calibration mappings, model vs experiment, the simulation runs and the
provenance. Works with whatever stages have run, and names the missing ones."""

from __future__ import annotations

HELP = "write the self-contained HTML report (processed/report/index.html)"


def add_arguments(p):
    p.add_argument(
        "--processed", default="processed", help="folder of the stage outputs (default processed/)"
    )
    p.add_argument(
        "--labdata",
        default="labdata",
        metavar="DIR",
        help="folder of the study's published tables; its Table 4 is shown for comparison "
        "(default labdata/, skipped if absent)",
    )
    p.add_argument(
        "--at",
        type=float,
        default=700.0,
        metavar="KPA",
        help="gauge pressure of the Table 4-style table [kPa] (default 700)",
    )


def run(args) -> int:
    from ..io.report import read_stages, write_report
    from ..report import render

    stages = read_stages(args.processed, args.labdata)
    html = render(stages, table4_pressure=args.at)
    path = write_report(html, args.processed)
    present = [
        n for n in ("experiments", "trendlines", "calibration") if getattr(stages, n) is not None
    ]
    missing = [
        n for n in ("experiments", "trendlines", "calibration") if getattr(stages, n) is None
    ]
    print(f"sandcal report: wrote {path} ({len(html) / 1e6:.1f} MB)")
    print(f"  from: {', '.join(present) or 'nothing yet'}")
    if missing:
        print(f"  not yet made: {', '.join(missing)} (the page says which command makes them)")
    return 0
