"""One LAMMPS run at chosen conditions, to look at: what ``sandcal simulate`` does.

:func:`conditions` turns a moisture content, a mass and a pressure into the
inputs of one run: the drive (period, stall torque) and the CED come from a
calibration (``calibration.nc``) or are given by hand, the bulk density from
``labdata/bulk_density.csv``. :func:`simulate_one` runs it with the particle
dumps and the snapshot pictures on and gathers the files in one folder.

Where a value comes from, when taken from a calibration:

* at a calibrated pressure point (moisture content): that point's own solved
  period and stall torque (CED), the values the calibration ran with;
* between or beyond them: the calibration's best fitted mapping (lowest AIC,
  attribute ``best_mapping``) evaluated there, flagged as extrapolated outside
  the calibrated range;
* without a usable mapping: the nearest calibrated point.

Each value's source is kept in :attr:`Conditions.sources`. The run itself is
:func:`simulate_one`, through :class:`sandcal.dem.Simulator`.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .seam import SimParams, SimResult

log = logging.getLogger(__name__)

#: default interval of the particle dumps [s of simulated time]
DUMP_INTERVAL = 0.05


@dataclass
class Conditions:
    """Inputs of one run and where each came from."""

    moisture: float
    mass: float
    pressure: float | None
    period: float
    t_stall: float
    ced: float
    bulk_density: float = 0.0
    sources: dict = field(default_factory=dict)
    #: the calibration's own sand contact settings at this moisture
    #: (``SimParams.sand`` pairs; ``()``: the model's)
    sand: tuple = ()

    def params(self, seed: int = 1) -> SimParams:
        return SimParams(
            mass=self.mass,
            ced=self.ced,
            period=self.period,
            t_stall=self.t_stall,
            seed=seed,
            bulk_density=self.bulk_density,
        )


def _mapping_value(cal, name: str, x: float) -> float | None:
    """The best fitted mapping *name* (``period``, ``t_stall``, ``ced``) at *x*, or None."""
    from .calibrate import MAPPINGS

    best = json.loads(cal.attrs.get("best_mapping", "{}") or "{}").get(name)
    if not best or f"{name}_fit_coef" not in cal or best not in MAPPINGS:
        return None
    coef = cal[f"{name}_fit_coef"].sel({f"{name}_model": best}).values
    _, f, k = MAPPINGS[best]
    c = coef[1:2] if best == "proportional" else coef[:k]
    if not np.all(np.isfinite(c)):
        return None
    v = float(f(float(x), *c))
    return v if math.isfinite(v) else None


def _from_calibration(cal, name: str, dim: str, x: float, unit: str) -> tuple[float, str]:
    """Value of variable *name* over *dim* at *x*, and a sentence saying where it came from."""
    grid = np.asarray(cal[dim].values, float)
    vals = np.asarray(cal[name].values, float)
    ok = np.isfinite(vals)
    if not ok.any():
        raise InputError(f"the calibration has no {name}", file=cal.encoding.get("source"))
    grid, vals = grid[ok], vals[ok]
    hit = np.isclose(grid, x, rtol=0, atol=1e-9)
    if hit.any():
        return float(vals[hit][0]), f"calibrated at {x:g} {unit}"
    lo, hi = float(grid.min()), float(grid.max())
    v = _mapping_value(cal, name, x)
    if v is not None and v > 0:
        best = json.loads(cal.attrs.get("best_mapping", "{}")).get(name)
        where = "" if lo <= x <= hi else f", EXTRAPOLATED beyond {lo:g}-{hi:g} {unit}"
        return v, f"{best} mapping at {x:g} {unit}{where}"
    i = int(np.argmin(np.abs(grid - x)))
    return float(vals[i]), f"nearest calibrated point {grid[i]:g} {unit} (no usable mapping)"


def _calibrated_bulk(cal, moisture: float) -> float | None:
    """The bulk density [kg/m^3] that the calibration *cal* (a Dataset)
    calibrated at *moisture*, or None."""
    if "bulk_density_calibrated" not in cal or moisture not in cal["moisture"].values:
        return None
    row = cal.sel(moisture=moisture)
    if not int(row["bulk_density_calibrated"]):
        return None
    return float(row["bulk_density"])


def _calibrated_mass_exponent(cal, moisture: float) -> float:
    """The bed's mass law that the calibration *cal* ran with at *moisture* (0: none)."""
    if "bulk_density_mass_exponent" not in cal or moisture not in cal["moisture"].values:
        return 0.0
    return float(cal["bulk_density_mass_exponent"].sel(moisture=moisture))


def _mass_exponent(path, moisture: float) -> float:
    """The bed's mass law at *moisture* from the bulk-density table (0: none given)."""
    from .io.labdata import bulk_mass_exponent_for

    return bulk_mass_exponent_for(path).get(float(moisture), 0.0)


def _bulk_density(path, moisture: float) -> tuple[float, str]:
    from .io.labdata import bulk_density_table

    table, path = bulk_density_table(path)
    if path is None:
        return 0.0, "simulator default (no labdata/bulk_density.csv)"
    if float(moisture) in table:
        return table[float(moisture)], f"{path}"
    ms = sorted(table)
    if not ms or not ms[0] <= moisture <= ms[-1]:
        raise InputError(
            f"no bulk density for {moisture:g} % moisture (add a row)", file=path, value=moisture
        )
    v = float(np.interp(moisture, ms, [table[m] for m in ms]))
    return v, f"{path}, interpolated between moisture contents"


def conditions(
    *,
    moisture: float,
    mass: float,
    pressure: float | None = None,
    ced: float | None = None,
    period: float | None = None,
    t_stall: float | None = None,
    calibration=None,
    bulk_density=None,
) -> Conditions:
    """The inputs of one run at *moisture* [percent], *mass* [kg] and *pressure* [kPa].

    Parameters
    ----------
    ced, period, t_stall : float, optional
        Set by hand [J/m^3, s, N m]; each one not given comes from *calibration*.
    calibration : path, optional
        ``calibration.nc``; needed only where a value is not set by hand (and
        then *pressure* is needed for the drive).
    bulk_density : path, optional
        CSV of the bulk density per moisture. Not given: the bulk density that
        *calibration* calibrated at this moisture, where it did, else
        ``labdata/bulk_density.csv`` where it exists, else the simulator's default.

    Raises
    ------
    InputError
        A bad number, a missing calibration or pressure, a moisture without a
        bulk density.
    """
    for what, v in (("--moisture", moisture), ("--mass", mass)):
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"{what} must be a number >= 0", value=v)
    for what, v in (("--period", period), ("--t-stall", t_stall)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{what} must be a positive number", value=v)
    if ced is not None and not (math.isfinite(ced) and ced >= 0):
        raise InputError("--ced must be a number >= 0", value=ced)
    if pressure is not None and not (math.isfinite(pressure) and pressure >= 0):
        raise InputError("--pressure must be a number >= 0", value=pressure)

    sources = {}
    for name, v in (("period", period), ("t_stall", t_stall), ("ced", ced)):
        if v is not None:
            sources[name] = "set by hand"
    if mass == 0 and ced is None:
        ced, sources["ced"] = 0.0, "no sand (mass 0)"
    missing = [n for n, v in (("period", period), ("t_stall", t_stall), ("ced", ced)) if v is None]
    have_cal = calibration is not None and Path(calibration).is_file()

    @functools.cache
    def opened():  # read once, and only where a value is taken from it
        from .io.calibration import open_calibration

        return open_calibration(calibration)

    if missing:
        flags = ", ".join("--" + n.replace("_", "-") for n in missing)
        if not have_cal:
            raise InputError(
                f"no calibration to take {flags} from: give them by hand or run "
                "'sandcal calibrate' first",
                file=calibration,
            )
        cal = opened()
        if (period is None or t_stall is None) and pressure is None:
            raise InputError("--pressure is needed to take the drive from the calibration")
        if period is None:
            period, sources["period"] = _from_calibration(cal, "period", "point", pressure, "kPa")
        if t_stall is None:
            t_stall, sources["t_stall"] = _from_calibration(
                cal, "t_stall", "point", pressure, "kPa"
            )
        if ced is None:
            ced, sources["ced"] = _from_calibration(cal, "ced", "moisture", moisture, "%")
        for k in missing:
            sources[k] += f" ({Path(calibration)})"
    rho = _calibrated_bulk(opened(), moisture) if bulk_density is None and have_cal else None
    if rho is not None:
        sources["bulk_density"] = f"calibrated ({Path(calibration)})"
        kappa = _calibrated_mass_exponent(opened(), moisture)
    else:
        rho, sources["bulk_density"] = _bulk_density(bulk_density, moisture)
        kappa = _mass_exponent(bulk_density, moisture)
    if kappa and mass > 0 and rho > 0:
        from .calibrate.settings import BULK_REFERENCE_MASS, bed_density

        rho = bed_density(rho, mass, kappa)
        sources["bulk_density"] += (
            f", x ({mass:g} kg / {BULK_REFERENCE_MASS:g} kg)^{kappa:g} (the bed's mass law)"
        )
    sand = ()
    if have_cal and mass > 0:
        from .calibrate.settings import calibration_sand

        sand = calibration_sand(opened()).get(float(moisture), ())
    if sand:
        given = ", ".join(f"{k} {v:g}" for k, v in sand)
        sources["sand"] = f"{given}: the calibration's contact law at this moisture"
    return Conditions(
        moisture=float(moisture),
        mass=float(mass),
        pressure=None if pressure is None else float(pressure),
        period=float(period),
        t_stall=float(t_stall),
        ced=float(ced),
        bulk_density=float(rho),
        sources=sources,
        sand=sand,
    )


@dataclass
class SingleRun:
    """What :func:`simulate_one` made."""

    conditions: Conditions
    result: SimResult
    out: Path
    #: the files in *out*: ``series``, ``snapshot``, ``dump`` (folder), ``deck``, ``log``
    files: dict = field(default_factory=dict)


def simulate_one(
    cond: Conditions,
    out,
    *,
    preset: str = "fast",
    workdir=None,
    seed: int = 1,
    dump_every: int | None = None,
    image_every: int = 0,
    mpi_ranks: int = 1,
    config: dict | None = None,
) -> SingleRun:
    """Run the LAMMPS model once at *cond* and gather its files in *out*.

    The run happens in ``<workdir>/runs/<key>/`` (default ``<out>/work``; pass the
    calibration's ``cache/dem`` to reuse its settled beds), with the particle
    dumps every *dump_every* steps (default: about every
    :data:`DUMP_INTERVAL` s of simulated time; 0: none), snapshot pictures
    every *image_every* steps (0: none) and one at the end. Copied to *out*:
    ``series.nc``, ``snapshot.jpg``, ``dump/`` (LAMMPS custom text dumps of the
    sand and the impeller, read by OVITO and ParaView), ``image/`` where made,
    ``run.in``, ``log.lammps`` and ``result.json``.
    """
    from .contact import sand_config
    from .dem import Simulator
    from .dem import config as cf

    out = Path(out)
    if cond.sand:  # the calibration's contact law at this moisture
        config = sand_config(config, dict(cond.sand))
    if dump_every is None:
        dt, _ = cf.timestep(cf.resolve(preset, config), 1.0)
        dump_every = max(1, round(DUMP_INTERVAL / dt))
    if dump_every < 0 or image_every < 0:
        raise InputError("dump and image intervals must be >= 0 steps")
    merged = dict(config or {})
    merged["numerics"] = {
        **merged.get("numerics", {}),
        "dump_every": int(dump_every),
        "image_every": int(image_every),
        "image_final": True,
    }
    sim = Simulator(
        preset=preset,
        config=merged,
        workdir=workdir if workdir is not None else out / "work",
        mpi_ranks=mpi_ranks,
    )
    res = sim(cond.params(seed))
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    rundir = Path(res.workdir) if res.workdir else None
    if rundir is not None and rundir.is_dir():
        for key, name in (
            ("series", "series.nc"),
            ("snapshot", "snapshot.jpg"),
            ("deck", "run.in"),
            ("log", "log.lammps"),
            ("result", "result.json"),
        ):
            src, dest = rundir / name, out / name
            if dest.is_file() and src.resolve() != dest.resolve():
                dest.unlink()  # a file of an earlier run must not pass for this one's
            if src.is_file():
                if src.resolve() != dest.resolve():
                    shutil.copy2(src, dest)
                files[key] = dest
        for key in ("dump", "image"):
            src, dest = rundir / key, out / key
            if dest.is_dir() and src.resolve() != dest.resolve():
                shutil.rmtree(dest)
            if src.is_dir():
                if src.resolve() != dest.resolve():
                    shutil.copytree(src, dest)
                files[key] = dest
    files["run_folder"] = rundir
    return SingleRun(cond, res, out, files)
