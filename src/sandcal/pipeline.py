"""The stages of sandcal on a processed folder: the one API under the CLI, the
demo and the notebook.

Each function runs one stage the way its ``sandcal`` command does, reading the
previous stage's output from *processed* and writing its own there::

    ingest(raw, processed)   # raw/ -> experiments.nc
    fit(processed)           # experiments.nc -> trendlines.nc (+ figures, rpm table)
    calibrate(processed)     # trendlines.nc -> calibration.nc (+ CSV, figures)
    report(processed)        # whatever exists -> report/index.html

They call the pure stage functions (:mod:`sandcal.ingest`, :mod:`sandcal.fit`,
:mod:`sandcal.calibrate`, :mod:`sandcal.report`) and the readers and writers of
:mod:`sandcal.io`; they print nothing (the commands decide what a person sees)
and return what they made.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import shlex
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .fit import FREE_K, MIN_POINTS, R2_MIN
from .io.modelconfig import model_config

log = logging.getLogger(__name__)

#: File names of the stage outputs in a processed folder.
EXPERIMENTS = "experiments.nc"
TRENDLINES = "trendlines.nc"
CALIBRATION = "calibration.nc"
FIGURES = "figures"

PathLike = str | os.PathLike


def ingest(
    raw: PathLike = "raw",
    processed: PathLike = "processed",
    *,
    expected_repeats: int = 5,
    command: str | None = None,
    show_progress: bool = True,
):
    """Read the lab logs in *raw* into ``<processed>/experiments.nc``.

    Returns
    -------
    sandcal.ingest.IngestSummary
        What was read (``.lines()`` is the text ``sandcal ingest`` prints).
    """
    from .ingest import ingest_folder

    if command is None:
        command = f"sandcal ingest {raw} --processed {processed}"
    return ingest_folder(
        raw,
        Path(processed) / EXPERIMENTS,
        command=command,
        expected_repeats=expected_repeats,
        show_progress=show_progress,
    )


@dataclass
class FitOutput:
    """What :func:`fit` made."""

    trendlines: object
    path: Path
    figures: list[Path] = field(default_factory=list)
    #: ``rpm_at(trendlines, at)`` and its CSV, when *at* was given
    table: object = None
    table_path: Path | None = None


def fit(
    processed: PathLike = "processed",
    *,
    experiments: PathLike | None = None,
    r2_min: float = R2_MIN,
    free_k: float = FREE_K,
    min_points: int = MIN_POINTS,
    at: float | None = None,
    figures: bool = True,
) -> FitOutput:
    """Fit the trendlines to ``<processed>/experiments.nc`` (or *experiments*).

    Writes ``trendlines.nc``, the fit figures under ``figures/`` (unless
    *figures* is false) and, with *at* [kPa], ``rpm_at_<at>kPa.csv``.
    """
    from . import __version__
    from .fit import fit_trendlines, rpm_at
    from .io.checksum import sha256_file
    from .io.experiments import open_experiments
    from .io.trendlines import write_rpm_table, write_trendlines

    processed = Path(processed)
    src = Path(experiments) if experiments else processed / EXPERIMENTS
    ds = open_experiments(src)
    trend = fit_trendlines(ds, r2_min=r2_min, free_k=free_k, min_points=min_points)
    parts = ["sandcal", "fit", "--processed", str(processed)]
    if experiments:
        parts += ["--experiments", str(experiments)]
    parts += ["--r2-min", f"{r2_min:g}", "--free-k", f"{free_k:g}", "--min-points", str(min_points)]
    if at is not None:
        parts += ["--at", f"{at:g}"]
    trend.attrs.update(
        sandcal_version=__version__,
        command=shlex.join(parts),
        created=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        source_sha256=json.dumps({src.name: sha256_file(src)}),
    )
    if "source_sha256" in ds.attrs:
        trend.attrs["experiments_source_sha256"] = ds.attrs["source_sha256"]
    out = FitOutput(trend, write_trendlines(trend, processed / TRENDLINES))
    if figures:
        out.figures = fit_figures(trend, processed / FIGURES, at)
    if at is not None:
        out.table = rpm_at(trend, at)
        out.table_path = write_rpm_table(out.table, processed / f"rpm_at_{at:g}kPa.csv")
    return out


def fit_figures(trend, figdir: PathLike, at: float | None = None) -> list[Path]:
    """Draw the fit figures into *figdir* (PNG, replaced atomically).

    The rpm-vs-moisture figure is at *at* [kPa], by default the highest pressure.
    """
    return _save(_fit_drawings(trend, at), Path(figdir))


def _fit_drawings(trend, at):
    """Draw the fit figures one at a time: ``(axes, file name)``."""
    from .fit import rpm_at
    from .plot import fit as plot

    for m in trend["moisture"].values:
        yield plot.plot_trendlines(trend, m), f"trendlines_{float(m):g}pct.png"
        yield (
            plot.plot_trendlines(trend, m, corrected=True),
            f"trendlines_{float(m):g}pct_corrected.png",
        )
    yield plot.plot_initial_states(trend), "initial_states.png"
    p = at if at is not None else float(trend["pressure"].max())
    yield plot.plot_rpm_vs_moisture(rpm_at(trend, p)), f"rpm_vs_moisture_{p:g}kPa.png"


def _save(drawings, figdir: Path) -> list[Path]:
    """Save each ``(axes, name)`` of *drawings* under *figdir* as it is drawn."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from .io.netcdf import save_figure

    return [save_figure(ax, figdir / name) for ax, name in drawings]


@dataclass
class CalibrationOutput:
    """What :func:`calibrate` made."""

    calibration: object
    path: Path
    csv_path: Path
    figures: list[Path] = field(default_factory=list)


#: Overrides of the DEM configuration for calibration runs: each run draws one
#: snapshot picture of the bed and the paddle at its end (``snapshot.jpg`` in its
#: folder, for the report); this does not change the run's numbers.
CALIBRATION_CONFIG = {"numerics": {"image_final": True}}


def simulator(
    kind="dem",
    processed="processed",
    *,
    preset="fast",
    mpi_ranks=1,
    model_config_file=None,
    se_target=0.0,
):
    """The simulator of a calibration: ``"dem"`` (LAMMPS, its run folders under
    ``<processed>/cache/dem``, with :data:`CALIBRATION_CONFIG` and *se_target*
    (``steady.se_target``, precision on demand) over the settings of
    *model_config_file*, see :func:`~sandcal.io.modelconfig.model_config`) or
    ``"standin"`` (the analytic stand-in).

    The LAMMPS simulator comes wrapped in :class:`~sandcal.contact.SandVariants`,
    so that a run with its own sand contact settings (``SimParams.sand``, a
    contact law per moisture) runs with them, in the same work folders."""
    if kind == "standin":
        from .standin import StandIn

        return StandIn()
    from .contact import lammps_simulator

    base = CALIBRATION_CONFIG | ({"steady": {"se_target": se_target}} if se_target > 0 else {})
    return lammps_simulator(
        preset=preset,
        config=model_config(model_config_file, preset, base),
        mpi_ranks=mpi_ranks,
        workdir=Path(processed) / "cache" / "dem",
    )


def _calibration_inputs(
    processed,
    sim,
    *,
    points,
    moistures,
    trendlines=None,
    preset="fast",
    mpi_ranks=1,
    max_runs=80,
    t_stall_guess=None,
    seed=1,
    bulk_density=None,
    calibrate_bulk=True,
    calibrate_dry_bulk=True,
    staged=False,
    verify_rounds=0,
    verify_seeds=1,
    model_config_file=None,
    precision=0.0,
    sand_contact=None,
    error_draws=0,
    dem_errors=False,
    dem_polish=False,
    surrogate="global",
):
    """The simulator, its kind (or None), the targets and the settings of a calibration."""
    from .calibrate import Settings
    from .calibrate.settings import BED_SCATTER_RPM, run_se_target
    from .errors import InputError
    from .fit import calibration_targets
    from .io.labdata import bulk_density_for, bulk_mass_exponent_for, read_sand_contact
    from .io.trendlines import open_trendlines

    kind = sim if isinstance(sim, str) else None
    for given, flag in (
        (model_config_file is not None, "--model-config"),
        (precision, "--precision"),
        (sand_contact is not None, "--sand-contact"),
    ):
        if given and kind != "dem":
            raise InputError(f"{flag} sets the DEM runs; it needs --simulator dem", value=kind)
    contact = read_sand_contact(sand_contact) if sand_contact is not None else {}
    trend = open_trendlines(Path(trendlines) if trendlines else processed / TRENDLINES)
    targets = calibration_targets(trend, list(points))
    floor = BED_SCATTER_RPM.get(preset, 0.0) if kind == "dem" else 0.0
    if kind is not None:
        se = run_se_target(precision, targets, floor) if precision else 0.0
        sim = simulator(
            kind,
            processed,
            preset=preset,
            mpi_ranks=mpi_ranks,
            model_config_file=model_config_file,
            se_target=se,
        )
    guess = t_stall_guess or getattr(sim, "t_stall_guess", None) or 5.0
    settings = Settings(
        t_stall_guess=float(guess),
        max_runs=max_runs,
        seed=seed,
        bed_scatter_rpm=floor,
        bulk_density=bulk_density_for(
            bulk_density, moistures if moistures is not None else targets["moisture"].values
        ),
        bulk_mass_exponent=bulk_mass_exponent_for(bulk_density),
        calibrate_bulk=bool(calibrate_bulk),
        calibrate_dry_bulk=bool(calibrate_dry_bulk),
        staged=bool(staged),
        verify_rounds=int(verify_rounds),
        verify_seeds=int(verify_seeds),
        sand_contact=contact,
        error_draws=int(error_draws),
        dem_errors=bool(dem_errors),
        dem_polish=bool(dem_polish),
        surrogate=str(surrogate),
    )
    return sim, kind, targets, settings


def calibrate(
    processed: PathLike = "processed",
    sim="dem",
    *,
    points: Sequence[float] = (300.0, 400.0, 500.0),
    moistures: Sequence[float] | None = None,
    masses=None,
    trendlines: PathLike | None = None,
    preset: str = "fast",
    mpi_ranks: int = 1,
    workers: int = 1,
    client=None,
    max_runs: int = 150,
    t_stall_guess: float | None = None,
    seed: int = 1,
    bulk_density: PathLike | None = None,
    calibrate_bulk: bool = True,
    calibrate_dry_bulk: bool = True,
    staged: bool = False,
    verify_rounds: int = 3,
    verify_seeds: int = 2,
    labdata: PathLike | None = "labdata",
    figures: bool = True,
    coarse_preset: str | None = None,
    fine_runs: int = 15,
    model_config_file: PathLike | None = None,
    precision: float = 0.0,
    sand_contact: PathLike | None = None,
    error_draws: int = 40,
    dem_errors: bool = False,
    dem_polish: bool = False,
    surrogate: str = "global",
) -> CalibrationOutput:
    """Calibrate against ``<processed>/trendlines.nc`` (or *trendlines*).

    *sim* is ``"dem"``, ``"standin"`` (see :func:`simulator`) or a simulator
    object. Runs are cached under ``<processed>/cache/runs``, so a rerun repeats
    nothing. *bulk_density* is the CSV of the bulk density per moisture
    (default ``labdata/bulk_density.csv``, where it exists): with
    *calibrate_bulk* (the default) the moist values are the centres of a prior
    and are calibrated with the CED, else they are fixed inputs; with
    *calibrate_dry_bulk* (the default) the dry value is calibrated too, in
    stages 1+2 (``Settings.calibrate_dry_bulk``). *staged* runs
    the points of one bed as one simulation with the drive stepped up
    (``Settings.staged``); *verify_rounds* runs the table's points at the final
    parameters (``Settings.verify_rounds``), those in contact on *verify_seeds*
    bed seeds (``Settings.verify_seeds``). The study's own
    calibration is read from *labdata* (where its tables are) and stored beside
    the result. With *coarse_preset* (multi-fidelity, :mod:`sandcal.calibrate.multifidelity`)
    a calibration with that preset runs first (from the cache where it has run
    before; written to ``calibration_<coarse_preset>.nc``), and at most
    *fine_runs* runs of *preset* correct it. *model_config_file* is a TOML
    file of DEM settings over the preset's (:func:`model_config`), for every
    preset of the calibration; it is part of every run's cache key, and its
    text is kept in ``calibration.nc``. *precision* > 0 (precision on demand)
    runs each DEM run until its rpm's error is that fraction of the smallest
    error a point carries in the fit (:func:`~sandcal.calibrate.settings.run_se_target`).
    *sand_contact* is a CSV of the sand contact law per moisture
    (:func:`~sandcal.io.labdata.read_sand_contact`, ``Settings.sand_contact``):
    the runs with sand at a moisture it lists take its frictions. *error_draws*
    (default 40) checks the errors by a bootstrap (``Settings.error_draws``);
    *dem_errors* takes the moist CEDs' from the DEM's own slopes where the
    bulk density is fixed (``Settings.dem_errors``, 2 runs more a moist point);
    *dem_polish* moves them to where the DEM's runs fit best (``Settings.dem_polish``);
    *surrogate* picks the one that steers the search (``Settings.surrogate``).
    Writes ``calibration.nc``, ``model_vs_experiment.csv`` and the calibration
    figures under ``figures/`` (unless *figures* is false).
    """
    from .calibrate import calibrate as run_calibration
    from .io.calibration import write_calibration, write_model_vs_experiment

    processed = Path(processed)
    inputs = dict(
        trendlines=trendlines, mpi_ranks=mpi_ranks, t_stall_guess=t_stall_guess,
        max_runs=max_runs, seed=seed, bulk_density=bulk_density, calibrate_bulk=calibrate_bulk,
        calibrate_dry_bulk=calibrate_dry_bulk, staged=staged, verify_rounds=verify_rounds,
        verify_seeds=verify_seeds, model_config_file=model_config_file, precision=precision,
        sand_contact=sand_contact, error_draws=error_draws, dem_errors=dem_errors,
        dem_polish=dem_polish, surrogate=surrogate,
    )  # fmt: skip
    sim, kind, targets, settings = _calibration_inputs(
        processed, sim, points=points, moistures=moistures, preset=preset, **inputs
    )
    common = dict(points=list(points), moistures=moistures, masses=masses, workers=workers)
    common |= dict(cache=processed / "cache" / "runs", client=client)
    if coarse_preset is not None:
        from . import fidelity

        kw = dict(points=common["points"], moistures=moistures, **inputs)
        c_sim, c_set, fine = fidelity.inputs(
            processed, kind, sim, settings, coarse_preset, fine_runs, **kw
        )
        ds = fidelity.calibrate(
            processed, sim, targets, fine, coarse_preset, c_sim, c_set, labdata, common
        )
    else:
        from .io.labdata import study_if_present

        study = study_if_present(labdata)
        ds = run_calibration(targets, sim, settings=settings, study=study, **common)
    opts = {"points": ",".join(f"{p:g}" for p in points), "preset": preset}
    opts |= {"coarse_preset": coarse_preset}
    opts |= {"simulator": kind, "workers": workers, "mpi_ranks": mpi_ranks}
    opts |= {"model_config": model_config_file, "precision": precision or None}
    ds.attrs["command"] = "sandcal calibrate " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in opts.items() if v is not None
    )
    if model_config_file is not None:
        ds.attrs["model_config"] = Path(model_config_file).read_text()
    out = CalibrationOutput(
        ds,
        write_calibration(ds, processed / CALIBRATION),
        write_model_vs_experiment(ds, processed / "model_vs_experiment.csv"),
    )
    if figures:
        out.figures = calibration_figures(ds, processed / FIGURES)
    return out


def calibration_plan(
    processed: PathLike = "processed",
    sim="dem",
    *,
    points: Sequence[float] = (300.0, 400.0, 500.0),
    moistures: Sequence[float] | None = None,
    masses=None,
    coarse_preset: str | None = None,
    fine_runs: int = 15,
    **options,
) -> list[dict]:
    """The dry run of :func:`calibrate`, with its arguments (``trendlines``,
    ``preset``, ``mpi_ranks``, ``max_runs``, ``t_stall_guess``, ``seed``,
    ``bulk_density``, ...): the simulations it would start with and their
    estimated cost (:func:`sandcal.calibrate.plan`; with *coarse_preset*, the
    coarse calibration's and then the fine runs',
    :func:`sandcal.calibrate.dryrun.plan_multifidelity`). Runs nothing."""
    from .calibrate import plan

    processed = Path(processed)
    sim, kind, targets, settings = _calibration_inputs(
        processed, sim, points=points, moistures=moistures, **options
    )
    if coarse_preset is not None:
        from . import fidelity

        options.pop("preset", None)
        kw = dict(points=list(points), moistures=moistures, **options)
        c_sim, c_set, fine = fidelity.inputs(
            processed, kind, sim, settings, coarse_preset, fine_runs, **kw
        )
        return fidelity.plan(
            processed,
            sim,
            targets,
            fine,
            coarse_preset,
            c_sim,
            c_set,
            points=kw["points"],
            moistures=moistures,
            masses=masses,
        )
    return plan(
        targets,
        sim,
        points=list(points),
        moistures=moistures,
        masses=masses,
        cache=processed / "cache" / "runs",
        settings=settings,
    )


def calibration_figures(cal, figdir: PathLike) -> list[Path]:
    """Draw the calibration figures into *figdir* (PNG, replaced atomically)."""
    return _save(_calibration_drawings(cal), Path(figdir))


def _calibration_drawings(cal):
    """Draw the calibration figures one at a time: ``(axes, file name)``."""
    from .plot import calibration as pc

    yield pc.plot_period(cal), "calibration_period.png"
    yield pc.plot_ced(cal), "calibration_ced.png"
    for m in cal["moisture"].values:
        yield pc.plot_model_vs_experiment(cal, m), f"model_vs_experiment_{float(m):g}pct.png"


def simulate(
    processed: PathLike = "processed",
    *,
    moisture: float,
    mass: float,
    pressure: float | None = None,
    ced: float | None = None,
    period: float | None = None,
    t_stall: float | None = None,
    out: PathLike | None = None,
    preset: str = "fast",
    seed: int = 1,
    bulk_density: PathLike | None = None,
    dump_every: int | None = None,
    image_every: int = 0,
    mpi_ranks: int = 1,
    model_config_file: PathLike | None = None,
):
    """One LAMMPS run at *moisture* [%], *mass* [kg] and *pressure* [kPa], to look at.

    *model_config_file*: DEM settings over the preset's, as for
    :func:`calibrate` (:func:`model_config`).

    The drive and the CED not given by hand come from ``<processed>/calibration.nc``
    (:func:`sandcal.single.conditions` says how); the run and its bed live in
    ``<processed>/cache/dem`` (beside the calibration's, whose beds it reuses), and
    its files are gathered in *out* (default
    ``<processed>/simulate/<moisture>pct_<mass>kg[_<pressure>kPa]``).

    Returns
    -------
    sandcal.single.SingleRun
    """
    from .single import conditions, simulate_one

    processed = Path(processed)
    cond = conditions(
        moisture=moisture,
        mass=mass,
        pressure=pressure,
        ced=ced,
        period=period,
        t_stall=t_stall,
        calibration=processed / CALIBRATION,
        bulk_density=bulk_density,
    )
    log.info(
        "simulate: period %.5g s (%s), T_stall %.5g N m (%s), CED %.5g J/m^3 (%s)",
        cond.period,
        cond.sources["period"],
        cond.t_stall,
        cond.sources["t_stall"],
        cond.ced,
        cond.sources["ced"],
    )
    if out is None:
        p = f"_{cond.pressure:g}kPa" if cond.pressure is not None else ""
        out = processed / "simulate" / f"{cond.moisture:g}pct_{cond.mass:g}kg{p}"
    return simulate_one(
        cond,
        out,
        preset=preset,
        workdir=processed / "cache" / "dem",
        seed=seed,
        dump_every=dump_every,
        image_every=image_every,
        mpi_ranks=mpi_ranks,
        config=model_config(model_config_file, preset, base={}),
    )


@dataclass
class ReportOutput:
    """What :func:`report` made."""

    path: Path
    stages: object
    #: length of the page [characters]
    size: int

    @property
    def present(self) -> list[str]:
        """The stages the page was built from."""
        return [
            n
            for n in ("experiments", "trendlines", "calibration")
            if getattr(self.stages, n) is not None
        ]

    @property
    def missing(self) -> list[str]:
        """The stages not made yet (the page names their commands)."""
        return [n for n in ("experiments", "trendlines", "calibration") if n not in self.present]


def report(
    processed: PathLike = "processed",
    *,
    labdata: PathLike | None = "labdata",
    table4_pressure: float = 700.0,
) -> ReportOutput:
    """Write ``<processed>/report/index.html`` from whatever stages have run.

    The study's Table 4 is read from *labdata* when it is there.
    """
    from .io.report import read_stages, write_report
    from .report import render

    stages = read_stages(processed, labdata)
    html = render(stages, table4_pressure=table4_pressure)
    return ReportOutput(write_report(html, processed), stages, len(html))
