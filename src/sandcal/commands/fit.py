"""Fit rpm-vs-pressure trendlines per moisture, mass and run to
processed/experiments.nc: regimes, OLS and errors-in-variables lines, R² check,
pooled lines and the initial-state baseline correction. Writes
processed/trendlines.nc and figures under processed/figures/; with --at,
prints and writes the rpm per moisture and mass at that pressure."""

from __future__ import annotations

import shlex
from pathlib import Path

HELP = "fit trendlines to processed/experiments.nc (writes processed/trendlines.nc)"


def add_arguments(p):
    from ..fit import FREE_K, MIN_POINTS, R2_MIN

    p.add_argument(
        "--processed",
        default="processed",
        metavar="DIR",
        help="folder of experiments.nc and the outputs (default processed/)",
    )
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
        "--report",
        action="append",
        default=[],
        metavar="M,MASS,RUN",
        help="print the full statsmodels report of one line (repeatable)",
    )
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")


def _line_key(text):
    from ..errors import InputError

    try:
        m, a, r = text.split(",")
        return float(m), float(a), int(r)
    except ValueError:
        raise InputError("--report wants MOISTURE,MASS,RUN", value=text) from None


def _table_text(tab) -> str:
    moist = [float(m) for m in tab["moisture"].values]
    head = "mass [kg]".ljust(10) + "".join(f"{m:>9g} %" for m in moist)
    rows = [f"rpm at {tab.attrs['pressure']:g} kPa, mean of runs (- = no value)", head]
    for mass in tab["mass"].values:
        vals = tab["pooled_rpm"].sel(mass=mass).values
        cells = "".join(f"{v:11.0f}" if v == v else f"{'-':>11s}" for v in vals)
        rows.append(f"{float(mass):<10g}{cells}")
    return "\n".join(rows)


def _table_csv(tab) -> str:
    from ..fit import REGIME_MEANINGS

    lines = [
        f"# sandcal fit --at {tab.attrs['pressure']:g}: rpm per moisture and mass at "
        f"{tab.attrs['pressure']:g} kPa (gauge), from the trendlines of a campaign; "
        "rpm is the mean over runs, rpm_sd the between-run sd, runs the runs with a value; "
        "rpm_corrected the mean after the initial-state baseline correction; "
        "regime_run<N> is each run's regime at that pressure.",
        "moisture_percent,mass_kg,rpm,rpm_sd,runs,rpm_corrected,"
        + ",".join(f"rpm_run{r}" for r in tab["run"].values)
        + ","
        + ",".join(f"regime_run{r}" for r in tab["run"].values),
    ]

    def f(v):
        return "" if v != v else f"{v:.1f}"

    for m in tab["moisture"].values:
        for a in tab["mass"].values:
            s = tab.sel(moisture=m, mass=a)
            runs = [f(float(v)) for v in s["rpm"].values]
            regs = [REGIME_MEANINGS[int(v)] for v in s["regime"].values]
            lines.append(
                f"{float(m):g},{float(a):g},{f(float(s['pooled_rpm']))},"
                f"{f(float(s['pooled_rpm_sd']))},{int(s['n_runs'])},"
                f"{f(float(s['pooled_rpm_corrected']))}," + ",".join(runs) + "," + ",".join(regs)
            )
    return "\n".join(lines) + "\n"


def _open_experiments(path):
    try:
        from ..io.experiments import open_experiments
    except ImportError:  # pragma: no cover - the reader ships with ingest
        open_experiments = None
    if open_experiments is not None:
        return open_experiments(path)
    import xarray as xr  # pragma: no cover

    from .. import schema  # pragma: no cover

    with xr.open_dataset(path) as ds:  # pragma: no cover
        ds = ds.load()
    schema.check(ds, schema.EXPERIMENTS, source=str(path))  # pragma: no cover
    return ds  # pragma: no cover


def write_figures(trend, figdir: Path, at: float | None = None) -> list[Path]:
    """Draw the fit figures into *figdir* (PNG, replaced atomically)."""
    import matplotlib

    matplotlib.use("Agg", force=False)

    from .. import plot
    from ..fit import rpm_at
    from ..io.netcdf import save_figure

    out = []

    def save(ax, name):
        out.append(save_figure(ax, figdir / name))

    for m in trend["moisture"].values:
        save(plot.plot_trendlines(trend, m), f"trendlines_{float(m):g}pct.png")
        save(
            plot.plot_trendlines(trend, m, corrected=True),
            f"trendlines_{float(m):g}pct_corrected.png",
        )
    save(plot.plot_initial_states(trend), "initial_states.png")
    p = at if at is not None else float(trend["pressure"].max())
    save(plot.plot_rpm_vs_moisture(rpm_at(trend, p)), f"rpm_vs_moisture_{p:g}kPa.png")
    return out


def _command(args) -> str:
    parts = ["sandcal", "fit", "--processed", str(args.processed)]
    if args.experiments:
        parts += ["--experiments", str(args.experiments)]
    parts += ["--r2-min", f"{args.r2_min:g}", "--free-k", f"{args.free_k:g}"]
    parts += ["--min-points", str(args.min_points)]
    if args.at is not None:
        parts += ["--at", f"{args.at:g}"]
    return shlex.join(parts)


def run(args) -> int:
    import datetime as dt
    import hashlib
    import json

    from .. import __version__
    from ..fit import fit_trendlines, line_report, rpm_at, summary
    from ..io.atomic import write_text_atomic
    from ..io.trendlines import write_trendlines

    processed = Path(args.processed)
    src = Path(args.experiments) if args.experiments else processed / "experiments.nc"
    keys = [_line_key(t) for t in args.report]
    ds = _open_experiments(src)
    trend = fit_trendlines(ds, r2_min=args.r2_min, free_k=args.free_k, min_points=args.min_points)
    h = hashlib.sha256(src.read_bytes()).hexdigest()
    trend.attrs.update(
        sandcal_version=__version__,
        command=_command(args),
        created=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        source_sha256=json.dumps({src.name: h}),
    )
    for k in ("source_sha256",):
        if k in ds.attrs:
            trend.attrs["experiments_source_sha256"] = ds.attrs[k]
    dest = write_trendlines(trend, processed / "trendlines.nc")
    print(f"sandcal fit: wrote {dest}")
    print(summary(trend))
    if not args.no_figures:
        figs = write_figures(trend, processed / "figures", args.at)
        print(f"figures: {len(figs)} in {processed / 'figures'}")
    if args.at is not None:
        tab = rpm_at(trend, args.at)
        print(_table_text(tab))
        csv = write_text_atomic(processed / f"rpm_at_{args.at:g}kPa.csv", _table_csv(tab))
        print(f"wrote {csv}")
    for m, a, r in keys:
        print(line_report(trend, m, a, r).summary())
    return 0
