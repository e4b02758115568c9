"""A synthetic calibration campaign made by a simulator itself, with a known answer.

The self-consistency check of the calibration (issue 9): take any simulator
behind the seam (:mod:`sandcal.seam`; the LAMMPS model
:class:`sandcal.dem.Simulator` or the analytic :class:`sandcal.standin.StandIn`),
a known *truth* (drive period and stall torque per pressure point, CED and bed
bulk density per moisture), and make the calibration targets that a lab would
have measured if the rig were that model:

* the no-sand (mass 0) baselines follow analytically from the drive and the
  bearing friction, ``w_b = w0 / (1 + c w0 / T_stall)``, as in
  :func:`sandcal.standin.make_targets`;
* every loaded point is the simulator's steady rpm at the truth (with the
  truth's contact law at that moisture, when it has one), the mean over
  one run per bed seed, with beds OTHER than the calibration's
  (``Settings.seed`` = 1 and its replicate 2), so the bed-to-bed scatter is part
  of the difference between the campaign and the calibration's model;
* the measurement noise (rpm standard error per run, runs, the day-to-day
  baseline spread) is added by the stand-in's own helpers, so the Dataset has
  exactly the schema of :func:`sandcal.standin.make_targets` and
  ``sandcal.fit.calibration_targets``.

:func:`recovery` then compares a calibration (``calibration.nc``) with the
truth, parameter by parameter, in standard errors.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..errors import Interrupted
from ..seam import SimParams, SimResult, sand_overrides
from ..standin import StandIn, _measured, _targets_dataset

log = logging.getLogger(__name__)

#: The calibrated parameters of ``calibration.nc`` that :func:`recovery` checks:
#: name -> (dimension, units). Those absent from a result are skipped.
PARAMETERS = {
    "period": ("point", "s"),
    "t_stall": ("point", "N m"),
    "ced": ("moisture", "J/m^3"),
    "bulk_density": ("moisture", "kg/m^3"),
}

#: Bed seeds of a calibration with the default settings (``Settings.seed`` and
#: its one seed replicate); a campaign must be built on other beds.
CALIBRATION_SEEDS = (1, 2)


@dataclass(frozen=True)
class CampaignTruth:
    """The known answer of a synthetic campaign.

    Parameters
    ----------
    period : dict
        Pressure point [kPa] -> drive period of rotation [s].
    t_stall : dict
        Pressure point [kPa] -> motor stall torque [N m].
    ced : dict
        Moisture [percent] -> cohesion energy density [J/m^3] (0 at 0 %).
    bulk_density : dict
        Moisture [percent] -> bulk density of the bed [kg/m^3].
    sand : dict, optional
        Moisture [percent] -> the sand contact law of its runs with sand, a
        dict of :data:`~sandcal.seam.SAND_KEYS` over the simulator's settings
        (as ``Settings.sand_contact``; ``sandcal calibrate --sand-contact``).
        A moisture not in it keeps the simulator's. It is a known input, not
        a calibrated parameter: the calibration of such a campaign is given
        the same table. The simulator must honour ``SimParams.sand``
        (:func:`sandcal.contact.lammps_simulator`).
    """

    period: dict
    t_stall: dict
    ced: dict
    bulk_density: dict
    sand: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("period", "t_stall", "ced", "bulk_density"):
            d = {float(k): float(v) for k, v in getattr(self, name).items()}
            object.__setattr__(self, name, d)
        if set(self.period) != set(self.t_stall):
            raise ValueError("period and t_stall must have the same pressure points")
        if set(self.ced) != set(self.bulk_density):
            raise ValueError("ced and bulk_density must have the same moistures")
        sand = {float(k): dict(sand_overrides(dict(v))) for k, v in self.sand.items()}
        unknown = sorted(set(sand) - set(self.ced))
        if unknown:
            raise ValueError(f"a contact law for moistures without a true CED: {unknown}")
        object.__setattr__(self, "sand", {k: v for k, v in sorted(sand.items()) if v})

    @property
    def points(self) -> np.ndarray:
        """Pressure points [kPa], ascending."""
        return np.array(sorted(self.period), dtype=float)

    @property
    def moistures(self) -> np.ndarray:
        """Moisture contents [percent], ascending."""
        return np.array(sorted(self.ced), dtype=float)

    def params(self, moisture: float, mass: float, point: float, seed: int) -> SimParams:
        """The simulation inputs of one point at the truth, on bed *seed*."""
        return SimParams(
            mass=float(mass),
            ced=self.ced[float(moisture)],
            period=self.period[float(point)],
            t_stall=self.t_stall[float(point)],
            seed=int(seed),
            bulk_density=self.bulk_density[float(moisture)],
            sand=sand_overrides(self.sand.get(float(moisture), {})) if mass > 0 else (),
        )

    def as_json(self) -> str:
        """The truth as JSON (keys as strings), for a Dataset attribute; the
        contact law only where it has one (so a truth without one reads as
        before it existed)."""
        d = asdict(self)
        if not d["sand"]:
            del d["sand"]
        return json.dumps({k: {f"{x:g}": v for x, v in t.items()} for k, t in d.items()})


def friction_of(sim) -> float:
    """Bearing friction coefficient ``c`` [N m s] of a seam simulator: the
    stand-in's ``friction`` or the LAMMPS model's ``drive.friction_coefficient``."""
    if hasattr(sim, "friction"):
        return float(sim.friction)
    cfg = getattr(sim, "cfg", None)
    if cfg is not None and "drive" in cfg:
        return float(cfg["drive"]["friction_coefficient"])
    raise TypeError(f"cannot tell the bearing friction of {type(sim).__name__}; pass friction=")


def no_sand_rpm(truth: CampaignTruth, friction: float) -> np.ndarray:
    """The no-sand steady rpm [1/min] at each pressure point of *truth*:
    ``w0 / (1 + c w0 / T_stall)``, ``w0 = 2 pi / period`` (the stand-in's formula)."""
    motor = StandIn(friction=friction)
    return np.array(
        [
            motor.steady_rpm(SimParams(0.0, 0.0, truth.period[p], truth.t_stall[p]))
            for p in truth.points
        ]
    )


def _run_once(sim, params: SimParams, cache=None) -> SimResult:
    """One run; a failed one is retried once at half the time step, as the
    calibration does. An interrupted run stops the campaign. With *cache* (a
    :class:`~sandcal.calibrate.runner.RunCache`) a finished run is kept there
    under its key (:func:`~sandcal.calibrate.runner.run_key`) and not run again."""
    if cache is not None:
        from ..calibrate.runner import run_key

        ident = sim.identity()
        key = run_key(params, ident)
        got = cache.get(key)
        if got is not None:
            return got
        res = _run_once(sim, params)
        cache.put(key, params, ident, res)
        return res
    res = sim(params)
    if res.status == "failed":
        log.warning("campaign run %s failed (%s); retrying at dt_scale 0.5", params, res.reason)
        res = sim(replace(params, dt_scale=0.5 * params.dt_scale))
    if res.interrupted:
        raise Interrupted(f"campaign run {params} was stopped: {res.reason}")
    return res


def simulate_truth(
    sim,
    truth: CampaignTruth,
    masses: Mapping[float, Iterable[float]],
    *,
    bed_seeds: Iterable[int] = (7,),
    workers: int = 1,
    friction: float | None = None,
    cache=None,
):
    """The simulator's steady rpm at the truth, per bed seed.

    Parameters
    ----------
    sim : callable
        ``sim(SimParams) -> SimResult`` (:mod:`sandcal.seam`).
    truth : CampaignTruth
    masses : dict
        Moisture [percent] -> masses [kg] of the campaign (0: the no-sand line);
        its keys are the campaign's moistures.
    bed_seeds : iterable of int
        Bed seeds of the campaign, one run per seed at every loaded point; none
        may be one of :data:`CALIBRATION_SEEDS`.
    workers : int
        Runs side by side (threads; each LAMMPS run is its own subprocess).
    cache : path or RunCache, optional
        Where the campaign's runs are kept (``sandcal.calibrate.runner.RunCache``),
        so that a campaign stopped part way goes on where it stopped; none by
        default. Use a folder of its own: the campaign's runs are not the
        calibration's.
    friction : float, optional
        Bearing friction ``c`` [N m s] for the no-sand line; default
        :func:`friction_of` *sim*.

    Returns
    -------
    xarray.DataArray
        ``rpm`` [1/min] over (``moisture``, ``mass``, ``point``, ``bed_seed``):
        the steady rpm of each run (0 where stalled), the analytic no-sand rpm
        at mass 0, NaN off the plan or where the run and its retry failed.
        ``attrs["n_runs"]`` counts the simulations made.
    """
    import xarray as xr

    seeds = [int(s) for s in bed_seeds]
    clash = sorted(set(seeds) & set(CALIBRATION_SEEDS))
    if not seeds or clash:
        raise ValueError(f"the campaign needs bed seeds other than the calibration's: {clash}")
    points = truth.points
    plan = {float(x): sorted({float(m) for m in ms}) for x, ms in masses.items()}
    unknown = sorted(set(plan) - set(truth.moistures))
    if unknown:
        raise ValueError(f"moistures without a true CED and bulk density: {unknown}")
    moist = np.array(sorted(plan), dtype=float)
    all_masses = np.array(sorted({m for ms in plan.values() for m in ms}), dtype=float)
    rpm = np.full((moist.size, all_masses.size, points.size, len(seeds)), np.nan)
    base = no_sand_rpm(truth, friction_of(sim) if friction is None else friction)
    jobs = []
    for i, x in enumerate(moist):
        for j, m in enumerate(all_masses):
            if m not in plan.get(x, ()):
                continue
            if m <= 0:
                rpm[i, j] = base[:, None]
                continue
            for k, p in enumerate(points):
                jobs += [
                    ((i, j, k, s), truth.params(x, m, p, seed)) for s, seed in enumerate(seeds)
                ]
    if cache is not None:
        from ..calibrate.runner import RunCache

        cache = cache if isinstance(cache, RunCache) else RunCache(cache)
    with ThreadPoolExecutor(max_workers=max(1, int(workers))) as pool:
        results = list(pool.map(lambda job: _run_once(sim, job[1], cache), jobs))
    for (idx, prm), res in zip(jobs, results, strict=True):
        if res.ok:
            rpm[idx] = max(float(res.rpm), 0.0)
        else:
            log.warning("campaign point %s left out: %s", prm, res.reason)
    coords = {
        "moisture": ("moisture", moist, {"units": "percent"}),
        "mass": ("mass", all_masses, {"units": "kg"}),
        "point": ("point", points, {"units": "kPa"}),
        "bed_seed": ("bed_seed", np.array(seeds), {"units": "1"}),
    }
    attrs = {
        "units": "1/min",
        "long_name": "steady rpm of the model at the truth",
        "n_runs": len(jobs),
    }
    return xr.DataArray(rpm, dims=tuple(coords), coords=coords, name="rpm", attrs=attrs)


def dem_targets(
    sim,
    truth: CampaignTruth,
    masses: Mapping[float, Iterable[float]],
    *,
    bed_seeds: Iterable[int] = (7,),
    runs: int = 2,
    rpm_se: float = 6.0,
    baseline_spread: float = 25.0,
    noise_seed: int = 0,
    workers: int = 1,
    friction: float | None = None,
    model_rpm=None,
    cache=None,
):
    """Calibration targets measured on the simulator itself at a known truth.

    Parameters
    ----------
    sim, truth, masses, bed_seeds, workers, friction, cache
        As for :func:`simulate_truth`.
    runs : int
        Runs (days) of the campaign per moisture.
    rpm_se : float
        Standard error of one run's corrected trendline rpm [1/min].
    baseline_spread : float
        Standard deviation of the day-to-day baseline offset [1/min].
    noise_seed : int
        Seed of the measurement noise.
    model_rpm : xarray.DataArray, optional
        The result of :func:`simulate_truth` when already at hand (no run is made).

    Returns
    -------
    xarray.Dataset
        The schema of :func:`sandcal.standin.make_targets` (``rpm``,
        ``pooled_rpm``, the baselines, ``valid``... over ``moisture``, ``mass``,
        ``point`` [kPa], ``run``); the attributes ``truth`` (JSON), ``bed_seeds``
        and ``n_campaign_runs`` say how it was made.
    """
    if model_rpm is None:
        model_rpm = simulate_truth(
            sim,
            truth,
            masses,
            bed_seeds=bed_seeds,
            workers=workers,
            friction=friction,
            cache=cache,
        )
    true = model_rpm.mean("bed_seed").values  # mean over the runs' rpm
    ref = no_sand_rpm(truth, friction_of(sim) if friction is None else friction)
    values = _measured(
        true,
        ref,
        np.random.default_rng(noise_seed),
        mass0=bool(model_rpm["mass"].values[0] == 0),
        runs=runs,
        rpm_se=rpm_se,
        baseline_spread=baseline_spread,
    )
    values["baseline_ref_rpm"] = ref
    n_sessions = model_rpm["moisture"].size * runs
    values["baseline_ref_rpm_se"] = np.full(ref.size, rpm_se / 3 / math.sqrt(n_sessions))
    ds = _targets_dataset(
        values,
        model_rpm["moisture"].values,
        model_rpm["mass"].values,
        model_rpm["point"].values,
        np.arange(1, runs + 1),
    )
    ds.attrs.update(
        source="sandcal.synth.dem_targets (synthetic, made by the simulator at a known truth)",
        truth=truth.as_json(),
        bed_seeds=[int(s) for s in model_rpm["bed_seed"].values],
        n_campaign_runs=int(model_rpm.attrs.get("n_runs", 0)),
    )
    return ds


def recovery(result, truth: CampaignTruth):
    """How far each calibrated parameter lies from the truth, in standard errors.

    Every parameter of :data:`PARAMETERS` present in *result* with its ``_se``
    is compared, at every coordinate value of its dimension.

    Parameters
    ----------
    result : xarray.Dataset
        A calibration (``calibration.nc``).
    truth : CampaignTruth

    Returns
    -------
    xarray.Dataset
        Over ``entry`` (one per parameter and point or moisture): ``parameter``
        and ``coordinate`` (the point [kPa] or moisture [percent]), ``truth``,
        ``estimate``, ``se``, ``z = (estimate - truth) / se``,
        ``relative_se = se / |truth|`` and ``fixed`` (a standard error of 0:
        held at its value by construction, like the CED of dry sand). An
        undefined standard error is NaN and so is its ``z``. The attribute
        ``worst_abs_z`` is the largest ``|z|`` of the parameters not fixed.
    """
    import xarray as xr

    rows = []
    for name, (dim, units) in PARAMETERS.items():
        if name not in result or f"{name}_se" not in result:
            continue
        known = getattr(truth, name)
        for at in result[dim].values:
            t = known[float(at)]
            est = float(result[name].sel({dim: at}))
            se = float(result[f"{name}_se"].sel({dim: at}))
            fixed = se == 0.0
            z = (est - t) / se if se > 0 else (0.0 if fixed and est == t else math.nan)
            rel = se / abs(t) if t != 0 else math.nan
            rows.append((name, float(at), units, t, est, se, z, rel, fixed))
    if not rows:
        raise ValueError("the result holds none of the calibrated parameters")
    cols = list(zip(*rows, strict=True))
    free = [abs(row[6]) for row in rows if not row[8]]
    # an undefined standard error (NaN) makes the worst z NaN: the check fails
    worst = math.nan if not free or any(math.isnan(v) for v in free) else max(free)
    data = {
        "parameter": ("entry", np.array(cols[0], dtype=object)),
        "coordinate": (
            "entry",
            np.array(cols[1]),
            {"long_name": "pressure point [kPa] or moisture [percent]"},
        ),
        "units": ("entry", np.array(cols[2], dtype=object)),
        "truth": ("entry", np.array(cols[3]), {"long_name": "true value"}),
        "estimate": ("entry", np.array(cols[4]), {"long_name": "calibrated value"}),
        "se": ("entry", np.array(cols[5]), {"long_name": "standard error of the estimate"}),
        "z": ("entry", np.array(cols[6]), {"units": "1", "long_name": "(estimate - truth) / se"}),
        "relative_se": ("entry", np.array(cols[7]), {"units": "1", "long_name": "se / |truth|"}),
        "fixed": ("entry", np.array(cols[8]), {"long_name": "held fixed (se = 0)"}),
    }
    return xr.Dataset(data, attrs={"worst_abs_z": worst})
