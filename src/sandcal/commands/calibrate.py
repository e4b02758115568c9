"""Calibrate the DEM impeller model against processed/trendlines.nc: drive
period per pressure from the no-sand baseline (stage 1), stall torque per
pressure from dry sand (stage 2, solved jointly with stage 1) and CED per
moisture (stage 3), with standard errors and fitted mappings. Every simulation
is cached under DIR/cache/runs/, so an interrupted or extended calibration
repeats no finished run. Writes DIR/calibration.nc, DIR/model_vs_experiment.csv
and figures under DIR/figures/."""

from __future__ import annotations

import logging
import math
from pathlib import Path

from ..errors import InputError

log = logging.getLogger(__name__)

HELP = "calibrate period, stall torque and CED against the trendlines (writes calibration.nc)"


def _floats(text, what):
    from ..errors import InputError

    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"{what} wants comma-separated numbers", value=text) from None
    if not vals or any(not math.isfinite(v) for v in vals):
        raise InputError(f"{what} wants comma-separated numbers", value=text)
    return vals


def add_arguments(p):
    p.add_argument(
        "--processed",
        default="processed",
        metavar="DIR",
        help="folder of trendlines.nc and the outputs (default processed/)",
    )
    p.add_argument(
        "--trendlines",
        default=None,
        metavar="FILE",
        help="trendlines file (default DIR/trendlines.nc)",
    )
    p.add_argument(
        "--points",
        default="300,400,500",
        metavar="P1,P2,...",
        help="pressure points [kPa] (default 300,400,500)",
    )
    p.add_argument(
        "--moistures",
        default=None,
        metavar="M1,M2,...",
        help="moistures [%%] to calibrate (default: the study's 0,2,4)",
    )
    p.add_argument(
        "--masses",
        default=None,
        metavar="K1,K2,...",
        help="masses [kg] used at every moisture (default: the study's "
        "0/10/12.5/15 kg at 0 %% and 0/7.5/10/12.5 kg at 2 and 4 %%); 'contact': "
        "at each moisture the masses measured in the contact regime at a point",
    )
    p.add_argument(
        "--preset",
        choices=("smoke", "fast", "report"),
        default="fast",
        help="DEM preset (default fast)",
    )
    p.add_argument(
        "--simulator",
        choices=("dem", "standin"),
        default="dem",
        help="dem: LAMMPS; standin: the analytic stand-in (a demonstration with "
        "a known answer, not the rig)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="simulations run side by side (default 1)",
    )
    p.add_argument(
        "--mpi-ranks", type=int, default=1, metavar="M", help="MPI ranks per LAMMPS run (default 1)"
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="submit the simulations to this Dask distributed scheduler",
    )
    p.add_argument(
        "--max-runs",
        type=int,
        default=80,
        metavar="N",
        help="most new simulations in this call (default 80)",
    )
    p.add_argument(
        "--t-stall-guess",
        type=float,
        default=None,
        metavar="NM",
        help="starting stall torque [N m] (default: the simulator's, else 5)",
    )
    p.add_argument("--seed", type=int, default=1, help="bed seed of the runs (default 1)")
    p.add_argument(
        "--bulk-density",
        default=None,
        metavar="CSV",
        help="bulk density of the sand per moisture content, sets each bed's height "
        "(default labdata/bulk_density.csv; replace it with your measurement)",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="print the planned simulations and their estimated cost, run nothing",
    )
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    p.add_argument(
        "--labdata",
        default="labdata",
        metavar="DIR",
        help="the study's published tables, shown beside the result "
        "(default labdata/, skipped if absent)",
    )


def _simulator(args, processed: Path):
    if args.simulator == "standin":
        from ..standin import StandIn

        return StandIn()
    from ..dem import Simulator

    from ..pipeline import CALIBRATION_CONFIG  # a snapshot picture at the end of each run

    return Simulator(
        preset=args.preset,
        config=CALIBRATION_CONFIG,
        mpi_ranks=args.mpi_ranks,
        workdir=processed / "cache" / "dem",
    )


def _figures(ds, figdir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg", force=False)

    from ..io.netcdf import save_figure
    from ..plot import calibration as pc

    out = []

    def save(ax, name):
        out.append(save_figure(ax, figdir / name))

    save(pc.plot_period(ds), "calibration_period.png")
    save(pc.plot_ced(ds), "calibration_ced.png")
    for m in ds["moisture"].values:
        save(pc.plot_model_vs_experiment(ds, m), f"model_vs_experiment_{float(m):g}pct.png")
    return out


def _study(folder):
    from ..io.labdata import FILES, read_study

    folder = Path(folder)
    if not all((folder / FILES[k]).is_file() for k in ("period", "ced", "rpm300_500")):
        return None
    return read_study(folder)


def run(args) -> int:
    from ..calibrate import RunCache, Settings, calibrate, plan, plan_table, summary
    from ..errors import InputError
    from ..fit import calibration_targets
    from ..io.calibration import write_calibration, write_model_vs_experiment
    from ..io.trendlines import open_trendlines

    processed = Path(args.processed)
    points = _floats(args.points, "--points")
    moistures = _floats(args.moistures, "--moistures") if args.moistures else None
    if args.masses == "contact":
        masses = "contact"
    else:
        masses = _floats(args.masses, "--masses") if args.masses else None
    if args.workers < 1:
        raise InputError("--workers must be at least 1", value=args.workers)
    trend = open_trendlines(
        Path(args.trendlines) if args.trendlines else processed / "trendlines.nc"
    )
    targets = calibration_targets(trend, points)
    sim = _simulator(args, processed)
    guess = args.t_stall_guess or getattr(sim, "t_stall_guess", None) or 5.0
    settings = Settings(
        t_stall_guess=float(guess),
        max_runs=args.max_runs,
        seed=args.seed,
        bulk_density=_bulk_density(args.bulk_density, targets, moistures),
    )
    common = dict(
        points=points,
        moistures=moistures,
        masses=masses,
        cache=RunCache(processed / "cache" / "runs"),
        settings=settings,
    )
    if args.dry_run:
        print(plan_table(plan(targets, sim, **common), args.workers))
        return 0
    client = None
    if args.scheduler:
        from distributed import Client

        client = Client(args.scheduler)
    try:
        ds = calibrate(
            targets, sim, workers=args.workers, client=client, study=_study(args.labdata), **common
        )
    finally:
        if client is not None:
            client.close()
    ds.attrs["command"] = "sandcal calibrate " + " ".join(
        f"--{k.replace('_', '-')} {v}"
        for k, v in vars(args).items()
        if k in ("points", "preset", "simulator", "workers", "mpi_ranks") and v is not None
    )
    nc = write_calibration(ds, processed / "calibration.nc")
    csv = write_model_vs_experiment(ds, processed / "model_vs_experiment.csv")
    print(summary(ds))
    print(f"wrote {nc} and {csv}")
    if not args.no_figures:
        figs = _figures(ds, processed / "figures")
        print(f"wrote {len(figs)} figures under {processed / 'figures'}")
    return 0


def _bulk_density(path, targets, moistures) -> dict[float, float]:
    """Bulk density per moisture from *path*; every moisture to calibrate must be there."""
    from ..io.labdata import read_bulk_density

    if path is None:
        path = Path("labdata") / "bulk_density.csv"
        if not path.is_file():
            log.warning("no %s: every bed gets the simulator's default bulk density", path)
            return {}
    table = read_bulk_density(path)
    wanted = moistures if moistures is not None else [float(m) for m in targets["moisture"].values]
    for m in wanted:
        if float(m) not in table:
            raise InputError(
                f"no bulk density for {float(m):g} % moisture (add a row)", file=path, value=m
            )
    return table
