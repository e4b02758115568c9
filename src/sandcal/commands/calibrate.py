"""Calibrate the DEM impeller model against processed/trendlines.nc: drive
period per pressure from the no-sand baseline (stage 1), stall torque per
pressure from dry sand (stage 2, solved jointly with stage 1) and CED per
moisture (stage 3), with standard errors and fitted mappings. Every simulation
is cached under DIR/cache/runs/, so an interrupted or extended calibration
repeats no finished run. Writes DIR/calibration.nc, DIR/model_vs_experiment.csv
and figures under DIR/figures/."""

from __future__ import annotations

import argparse

from ..errors import InputError
from . import options

HELP = "calibrate period, stall torque and CED against the trendlines (writes calibration.nc)"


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
    options.add_calibration(p, workers=1, workers_help="simulations run side by side (default 1)")
    options.add_model_config(p)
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
        default=150,
        metavar="N",
        help="most new simulations in this call (default 150)",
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
        "(default labdata/bulk_density.csv; replace it with your measurement); the moist "
        "values are the centres of a prior and are calibrated with the CED",
    )
    p.add_argument(
        "--sand-contact",
        default=None,
        metavar="CSV",
        help="the sand contact law per moisture content: columns moisture_percent and any of "
        "friction, wall_friction, rolling_friction (a blank cell, or a moisture without a row, "
        "keeps the model's value); the runs with sand at a listed moisture use them "
        "(docs/calibration.md, 'A contact law per moisture')",
    )
    p.add_argument(
        "--staged",
        action="store_true",
        help="run the pressure points of one bed as one simulation, the drive stepped up "
        "as the lab does (each point starts from the flow of the one before)",
    )
    p.add_argument(
        "--fixed-bulk-density",
        action="store_true",
        help="do not calibrate the bulk densities, dry or moist: use the table's values as "
        "they are (with a measured table, this leaves the CED the only moist parameter)",
    )
    p.add_argument(
        "--fixed-dry-bulk-density",
        action="store_true",
        help="do not calibrate the dry bulk density (by default it is, in stages 1+2, with "
        "the table's value as the centre of a prior: how high a dry bed stands in the stirred "
        "drum, hence how deep the paddle dips in)",
    )
    # the default since 2026-12-20; kept so that the commands of earlier records still run
    p.add_argument("--calibrate-dry-bulk-density", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--verify-rounds",
        type=int,
        default=3,
        metavar="N",
        help="after the search, run every point with sand at the final parameters and solve "
        "again, up to N times (until converged); the answer is the round whose runs fit the "
        "experiment best, so the model table is the model at its answer; a round that fits "
        "worse than an earlier one is followed by one half of the way back (a backtrack); "
        "a moisture whose points fit better in another round takes its CED and bulk density "
        "from there when the two rounds' drives agree at its points (default 3; 0: the "
        "table holds the closest runs, up to the tolerance away, as the surrogate judges)",
    )
    p.add_argument(
        "--error-draws",
        type=int,
        default=40,
        metavar="N",
        help="check every standard error by a bootstrap of N solves (about 0.25 s each) with "
        "the targets redrawn and the surrogate's own measured prediction error added; each "
        "error is then at least that spread (default 40; 0: the linear propagation only, "
        "which trusts the surrogate's curvature)",
    )
    p.add_argument(
        "--surrogate",
        choices=("global", "local"),
        default="global",
        help="the surrogate that steers the search: global (default: one anchor per moisture "
        "and mass) or local (anchors weighted by how near each run's CED and bulk density "
        "are; it predicted new runs better on one of three calibrations' paths)",
    )
    p.add_argument(
        "--dem-errors",
        action="store_true",
        help="with --fixed-bulk-density: take the moist CEDs' standard errors from the DEM's "
        "own slopes instead of the surrogate's; after the verification, each moist point is "
        "run on the answer's bed with the CED moved to either side (36 runs more for the "
        "study's points)",
    )
    p.add_argument(
        "--dem-polish",
        action="store_true",
        help="after the verification, move each moist CED to where the DEM's own runs fit "
        "best, the drive and the bed held at the answer: each moist point is run at two CEDs "
        "either side and at the CED their parabolas fit best; the move is kept only if those "
        "runs fit better (54 runs more for the study's points, and a second round where a move "
        "reached its span's edge; --dem-errors then takes the slope from the same runs)",
    )
    p.add_argument(
        "--verify-seeds",
        type=int,
        default=2,
        metavar="N",
        help="in the verification rounds (and after --dem-polish, at the polished points), run "
        "each point the model has in contact with the sand on N bed seeds and take their "
        "mean (one bed's rpm scatters by up to 8 rpm there "
        "with the fast preset; default 2; 1: one bed per point)",
    )
    p.add_argument(
        "--precision",
        type=float,
        default=0.0,
        metavar="F",
        help="precision on demand: each DEM run goes on after it is steady until its rpm's "
        "error is F times the smallest error a point carries in the fit (its lab error and "
        "the preset's bed-to-bed scatter), or to the preset's t_max (e.g. 0.25; default 0: "
        "each run stops when steady)",
    )
    p.add_argument(
        "--coarse-preset",
        default=None,
        metavar="PRESET",
        help="multi-fidelity: calibrate with this (coarse, cheap) preset first, from the "
        "cache where it has run before, then correct it with at most --fine-runs runs of "
        "--preset (e.g. --preset r3mm --coarse-preset fast)",
    )
    p.add_argument(
        "--fine-runs",
        type=int,
        default=15,
        metavar="N",
        help="most new runs of --preset in a multi-fidelity calibration (default 15; "
        "runs in the cache do not count)",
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


def show(out) -> None:
    """Print what the calibration wrote and found."""
    from ..calibrate import summary

    print(summary(out.calibration))
    print(f"wrote {out.path} and {out.csv_path}")
    if out.figures:
        print(f"wrote {len(out.figures)} figures under {out.figures[0].parent}")


def run(args) -> int:
    from .. import pipeline
    from ..calibrate import plan_table

    if args.workers < 1:
        raise InputError("--workers must be at least 1", value=args.workers)
    if args.fine_runs < 0:
        raise InputError("--fine-runs must be at least 0", value=args.fine_runs)
    if args.verify_seeds < 1:
        raise InputError("--verify-seeds must be at least 1", value=args.verify_seeds)
    if args.dem_errors and not args.fixed_bulk_density:
        raise InputError(
            "--dem-errors needs --fixed-bulk-density: with the bulk density calibrated, the "
            "CED and the bed height trade along a valley, where the noise of the DEM's slopes "
            "makes the CED's error too small (docs/calibration.md, 'Uncertainties')",
            value="--dem-errors",
        )
    if args.dem_polish and args.verify_rounds < 1:
        raise InputError(
            "--dem-polish needs a verified answer (--verify-rounds 1 or more): it moves the CED "
            "from the answer's own runs",
            value=f"--verify-rounds {args.verify_rounds}",
        )
    if args.error_draws < 0 or args.error_draws == 1:
        raise InputError("--error-draws must be 0 or at least 2", value=args.error_draws)
    if not 0 <= args.precision <= 1:
        raise InputError("--precision must be in [0, 1]", value=args.precision)
    masses = args.masses
    if masses not in (None, "contact"):
        masses = options.floats(masses, "--masses")
    kw = dict(
        points=options.floats(args.points, "--points"),
        moistures=options.floats(args.moistures, "--moistures") if args.moistures else None,
        masses=masses,
        trendlines=args.trendlines,
        preset=args.preset,
        mpi_ranks=args.mpi_ranks,
        max_runs=args.max_runs,
        t_stall_guess=args.t_stall_guess,
        seed=args.seed,
        bulk_density=args.bulk_density,
        calibrate_bulk=not args.fixed_bulk_density,
        calibrate_dry_bulk=not (args.fixed_bulk_density or args.fixed_dry_bulk_density),
        staged=args.staged,
        verify_rounds=args.verify_rounds,
        verify_seeds=args.verify_seeds,
        model_config_file=args.model_config,
        precision=args.precision,
        sand_contact=args.sand_contact,
        error_draws=args.error_draws,
        dem_errors=args.dem_errors,
        dem_polish=args.dem_polish,
        surrogate=args.surrogate,
    )
    if args.dry_run:
        rows = pipeline.calibration_plan(
            args.processed,
            args.simulator,
            coarse_preset=args.coarse_preset,
            fine_runs=args.fine_runs,
            **kw,
        )
        print(plan_table(rows, args.workers))
        return 0
    client = None
    if args.scheduler:
        from distributed import Client

        client = Client(args.scheduler)
    try:
        out = pipeline.calibrate(
            args.processed,
            args.simulator,
            workers=args.workers,
            client=client,
            labdata=args.labdata,
            figures=not args.no_figures,
            coarse_preset=args.coarse_preset,
            fine_runs=args.fine_runs,
            **kw,
        )
    finally:
        if client is not None:
            client.close()
    show(out)
    return 0
