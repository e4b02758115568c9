"""Write processed/report/index.html: one self-contained page with the campaign,
the trendlines and R², the initial-state baselines, the Table 4-style table,
the calibration mappings, model vs experiment, the simulation runs and the
provenance. Works with whatever stages have run, and names the missing ones."""

from __future__ import annotations

from . import options

HELP = "write the self-contained HTML report (processed/report/index.html)"


def add_arguments(p):
    options.add_processed(p, "folder of the stage outputs")
    options.add_labdata(
        p,
        "folder of the study's published tables; its Table 4 is shown for comparison "
        "(default labdata/, skipped if absent)",
    )
    p.add_argument(
        "--at",
        type=float,
        default=700.0,
        metavar="KPA",
        help="gauge pressure of the Table 4-style table [kPa] (default 700)",
    )


def show(out) -> None:
    """Print where the page went and what it was built from."""
    print(f"sandcal report: wrote {out.path} ({out.size / 1e6:.1f} MB)")
    print(f"  from: {', '.join(out.present) or 'nothing yet'}")
    if out.missing:
        print(f"  not yet made: {', '.join(out.missing)} (the page says which command makes them)")


def run(args) -> int:
    from .. import pipeline

    show(pipeline.report(args.processed, labdata=args.labdata, table4_pressure=args.at))
    return 0
