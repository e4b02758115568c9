"""Fit rpm-vs-pressure trendlines per moisture, mass and run to
processed/experiments.nc: regimes, OLS and errors-in-variables lines, R² check,
pooled lines and the initial-state baseline correction. Writes
processed/trendlines.nc and figures under processed/figures/; with --at,
prints and writes the rpm per moisture and mass at that pressure."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import options

HELP = "fit trendlines to processed/experiments.nc (writes processed/trendlines.nc)"


def add_arguments(p):
    from ..fit import FREE_K, MIN_POINTS, R2_MIN

    options.add_processed(p, "folder of experiments.nc and the outputs")
    p.add_argument(
        "--experiments",
        default=None,
        metavar="FILE",
        help="experiments file (default DIR/experiments.nc)",
    )
    p.add_argument(
        "--r2-min",
        type=float,
        default=R2_MIN,
        metavar="R2",
        help=f"flag lines with R² below this (default {R2_MIN})",
    )
    p.add_argument(
        "--at",
        type=float,
        default=None,
        metavar="KPA",
        help="print rpm per moisture and mass at this gauge pressure [kPa] and "
        "write it to DIR/rpm_at_<KPA>kPa.csv",
    )
    p.add_argument(
        "--free-k",
        type=float,
        default=FREE_K,
        metavar="K",
        help=f"free-rotation tolerance in standard deviations (default {FREE_K:g})",
    )
    p.add_argument(
        "--min-points",
        type=int,
        default=MIN_POINTS,
        metavar="N",
        help=f"fewest pressure steps of a line (default {MIN_POINTS})",
    )
    p.add_argument(
        "--summary",
        action="append",
        default=[],
        metavar="M,MASS,RUN",
        help="print the full statsmodels summary of one line (repeatable)",
    )
    # the old name of --summary, kept working for scripts; hidden from --help
    p.add_argument(
        "--report", action="append", default=[], dest="report_alias", help=argparse.SUPPRESS
    )
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")


def _line_key(text):
    from ..errors import InputError

    try:
        m, a, r = text.split(",")
        return float(m), float(a), int(r)
    except ValueError:
        raise InputError("--summary wants MOISTURE,MASS,RUN", value=text) from None


def _table_text(tab) -> str:
    moist = [float(m) for m in tab["moisture"].values]
    head = "mass [kg]".ljust(10) + "".join(f"{m:>9g} %" for m in moist)
    rows = [f"rpm at {tab.attrs['pressure']:g} kPa, mean of runs (- = no value)", head]
    for mass in tab["mass"].values:
        vals = tab["pooled_rpm"].sel(mass=mass).values
        cells = "".join(f"{v:11.0f}" if v == v else f"{'-':>11s}" for v in vals)
        rows.append(f"{float(mass):<10g}{cells}")
    return "\n".join(rows)


def show(out, processed) -> None:
    """Print what the fit wrote and found."""
    from ..fit import summary

    print(f"sandcal fit: wrote {out.path}")
    print(summary(out.trendlines))
    if out.figures:
        print(f"figures: {len(out.figures)} in {Path(processed) / 'figures'}")
    if out.table is not None:
        print(_table_text(out.table))
        print(f"wrote {out.table_path}")


def run(args) -> int:
    from .. import pipeline
    from ..fit import line_summary

    if args.report_alias:
        print("sandcal fit: --report is deprecated; use --summary", file=sys.stderr)
    keys = [_line_key(t) for t in args.summary + args.report_alias]
    out = pipeline.fit(
        args.processed,
        experiments=args.experiments,
        r2_min=args.r2_min,
        free_k=args.free_k,
        min_points=args.min_points,
        at=args.at,
        figures=not args.no_figures,
    )
    show(out, args.processed)
    for m, a, r in keys:
        print(line_summary(out.trendlines, m, a, r).summary())
    return 0
