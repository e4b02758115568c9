"""Analytic stand-in for the DEM impeller model, with a known answer.

The stand-in implements the simulator seam of :mod:`sandcal.seam`
(``sim(SimParams) -> SimResult`` plus ``identity()`` and ``estimate_cost()``)
with closed-form physics, so the whole calibration can be run and tested in
milliseconds and its result checked against the true parameters.

It uses the same torque-driven motor as the LAMMPS model and a sand resistance
torque that is deliberately *not* of the form the calibration's surrogate
assumes, so the calibration's search and verification loop is exercised.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .calibrate.settings import bed_density
from .seam import SimParams, SimResult

RAD_PER_RPM = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class StandIn:
    """Closed-form impeller model.

    Parameters
    ----------
    friction : float
        Bearing friction coefficient ``c`` [N m s]: friction torque ``c*omega``.
    k_static : float
        Static (rate-independent) sand torque coefficient [N m / kg^mass_exponent].
    mass_exponent : float
        Exponent of the added mass in the static torque [1].
    k_rate : float
        Rate-dependent sand torque coefficient [N m / (kg (rad/s)^rate_exponent)].
    rate_exponent : float
        Exponent of the shaft speed in the rate-dependent torque [1].
    ced_ref : float
        Cohesion energy density that scales the cohesive strengthening [J/m^3].
    ced_exponent : float
        Exponent of ``(1 + ced/ced_ref)`` in the static torque [1].
    bulk_ref : float
        Bulk density [kg/m^3] at which *mass* is the mass that counts; a run at
        bulk density ``rho`` stands as high as ``mass * bulk_ref / rho`` would
        at ``bulk_ref`` and weighs ``rho / bulk_ref`` as much per volume (a
        ``SimParams.bulk_density`` of 0 means ``bulk_ref``).
    breakaway : float
        The torque that starts the bed from rest, as a multiple of its static
        part [1]: a paddle at rest stalls where ``breakaway`` times the static
        torque reaches ``T_stall``, although the flowing bed would resist less
        (like a DEM bed, which must first be broken; 1: no difference).
    noise_rpm : float
        Standard deviation of the steady rpm of one run [1/min]; the noise is a
        deterministic function of all inputs, ``seed`` included, so a seed
        replicate draws new noise and a repeated call returns the same result.

    Notes
    -----
    Motor torque ``T_m = T_stall (1 - omega/omega0)`` with ``omega0 = 2 pi/period``;
    bearing friction ``c omega``; sand torque

    .. math::

        T_s(\\omega) = f \\left[k_s (m/f - m_0)_+^a (1 + E/E_r)^e + k_r (m/f) (1 + E/(2 E_r))
        \\omega^r\\right], \\quad f = \\rho / \\rho_{ref}

    (a bed of bulk density ``rho`` stands as high as the mass ``m/f`` of the
    reference sand, and each volume of it weighs ``f`` times as much).

    The steady speed solves ``T_m - c omega = T_s(omega)``; it is zero (stall)
    where ``breakaway`` times the static part reaches ``T_stall``. The no-sand speed is
    ``omega0 / (1 + c omega0 / T_stall)`` exactly, without noise. The reported
    sand torque is the torque balance at the reported (noisy) speed, as the
    time average of a steady DEM run is.
    """

    friction: float = 0.02
    k_static: float = 0.008
    mass_exponent: float = 2.5
    k_rate: float = 0.012
    rate_exponent: float = 0.5
    ced_ref: float = 10000.0
    ced_exponent: float = 0.7
    bulk_ref: float = 1550.0
    onset_mass: float = 0.0
    breakaway: float = 1.0
    noise_rpm: float = 3.0

    # --- the seam -------------------------------------------------------
    def identity(self) -> dict:
        """Everything besides :class:`SimParams` that determines a result."""
        return {"simulator": "sandcal.standin", "version": 1, **asdict(self)}

    def estimate_cost(self, params: SimParams) -> float:
        """Nominal cost of one run [s] (the stand-in itself takes microseconds)."""
        return 0.001 * (1.0 + params.mass)

    def __call__(self, params: SimParams) -> SimResult:
        omega0 = 2.0 * math.pi / params.period
        w = self.steady_omega(params)
        noise = 0.0
        if params.mass > 0 and w > 0:
            noise = self.noise_rpm * RAD_PER_RPM * _normal(params)
        w = max(w + noise, 0.0)
        motor = params.t_stall * (1.0 - w / omega0)
        friction = self.friction * w
        return SimResult(
            status="ok",
            rpm=w / RAD_PER_RPM,
            rpm_se=self.noise_rpm if params.mass > 0 else 0.0,
            steady=True,
            sand_torque=motor - friction,
            sand_torque_se=self.noise_rpm * RAD_PER_RPM * (params.t_stall / omega0 + self.friction),
            motor_torque=motor,
            friction_torque=friction,
            wall_s=0.0,
        )

    # --- the physics ------------------------------------------------------
    def _bulk_factor(self, bulk: float) -> float:
        return (bulk if bulk > 0 else self.bulk_ref) / self.bulk_ref

    def static_torque(self, mass: float, ced: float, bulk: float = 0.0) -> float:
        """Rate-independent sand torque [N m] for *mass* [kg], *ced* [J/m^3] and
        bulk density *bulk* [kg/m^3] (0: ``bulk_ref``)."""
        if mass <= 0:
            return 0.0
        f = self._bulk_factor(bulk)
        return (
            f
            * self.k_static
            * max(mass / f - self.onset_mass, 0.0) ** self.mass_exponent
            * (1.0 + ced / self.ced_ref) ** self.ced_exponent
        )

    def sand_torque(self, mass: float, ced: float, omega: float, bulk: float = 0.0) -> float:
        """Sand resistance torque [N m] at shaft speed *omega* [rad/s]."""
        if mass <= 0:
            return 0.0
        rate = self.k_rate * mass * (1.0 + 0.5 * ced / self.ced_ref)
        return self.static_torque(mass, ced, bulk) + rate * max(omega, 0.0) ** self.rate_exponent

    def steady_omega(self, params: SimParams) -> float:
        """Noise-free steady shaft speed [rad/s]."""
        from scipy.optimize import brentq

        omega0 = 2.0 * math.pi / params.period
        t_stall = params.t_stall
        if params.mass <= 0:
            return omega0 / (1.0 + self.friction * omega0 / t_stall)
        bulk = params.bulk_density
        if self.breakaway * self.static_torque(params.mass, params.ced, bulk) >= t_stall:
            return 0.0

        def balance(w):
            return (
                t_stall * (1.0 - w / omega0)
                - self.friction * w
                - self.sand_torque(params.mass, params.ced, w, bulk)
            )

        return brentq(balance, 0.0, omega0, xtol=1e-12)

    def steady_rpm(self, params: SimParams) -> float:
        """Noise-free steady shaft speed [1/min]."""
        return self.steady_omega(params) / RAD_PER_RPM


def _normal(params: SimParams) -> float:
    """A standard normal number fixed by all inputs (seed included)."""
    blob = json.dumps(params.as_dict(), sort_keys=True).encode()
    seed = int.from_bytes(hashlib.sha256(blob).digest()[:8], "little")
    return float(np.random.default_rng(seed).standard_normal())


@dataclass(frozen=True)
class Truth:
    """The known answer of a stand-in calibration problem.

    ``period`` [s] and ``t_stall`` [N m] map pressure points [kPa] to the true
    drive; ``ced`` [J/m^3] maps moisture [percent] to the true CED;
    ``bulk_density`` [kg/m^3] maps moisture to the true bulk density of the
    bed (empty, or a moisture missing: the simulator's default);
    ``bulk_mass_exponent`` [1] maps moisture to the bed's mass law (a bed of
    mass m stands at ``bulk_density (m / 10 kg)^exponent``,
    ``calibrate.settings.bed_density``; missing: one density at every mass).
    """

    period: dict
    t_stall: dict
    ced: dict
    bulk_density: dict = field(default_factory=dict)
    bulk_mass_exponent: dict = field(default_factory=dict)


DEFAULT_TRUTH = Truth(
    period={300.0: 0.28, 400.0: 0.2, 500.0: 0.155},
    t_stall={300.0: 6.0, 400.0: 8.0, 500.0: 10.0},
    ced={0.0: 0.0, 2.0: 4000.0, 4.0: 8000.0},
)

DEFAULT_MASSES = {
    0.0: (0.0, 10.0, 12.5, 15.0),
    2.0: (0.0, 7.5, 10.0, 12.5),
    4.0: (0.0, 7.5, 10.0, 12.5),
}


def make_targets(
    sim: StandIn | None = None,
    truth: Truth = DEFAULT_TRUTH,
    masses: dict | None = None,
    *,
    runs: int = 2,
    rpm_se: float = 6.0,
    baseline_spread: float = 25.0,
    seed: int = 0,
):
    """Calibration targets (the schema of ``sandcal.fit.calibration_targets``)
    generated from the stand-in's true answer plus measurement noise.

    Parameters
    ----------
    sim : StandIn, optional
        The stand-in whose noise-free rpm are the truth.
    truth : Truth
        True drive per pressure point and CED per moisture.
    masses : dict, optional
        Masses [kg] per moisture [percent]; default: the report's selection.
    runs : int
        Number of runs (days) per moisture.
    rpm_se : float
        Standard error of one run's corrected trendline rpm [1/min].
    baseline_spread : float
        Standard deviation of the day-to-day baseline offset [1/min].
    seed : int
        Seed of the measurement noise.

    Returns
    -------
    xarray.Dataset
        ``rpm``, ``rpm_se``, ``rpm_raw``, ``pooled_rpm``, ``pooled_rpm_se``,
        ``baseline_rpm``, ``baseline_rpm_se``, ``baseline_ref_rpm``,
        ``baseline_ref_rpm_se``, ``valid`` over ``moisture``, ``mass``,
        ``point`` [kPa], ``run``.
    """
    sim = sim or StandIn()
    masses = masses or DEFAULT_MASSES
    rng = np.random.default_rng(seed)
    moist = np.array(sorted(truth.ced), dtype=float)
    points = np.array(sorted(truth.period), dtype=float)
    all_masses = np.array(sorted({m for ms in masses.values() for m in ms}), dtype=float)
    true = _true_rpm(sim, truth, masses, moist, all_masses, points)
    ref = np.array(
        [sim.steady_rpm(SimParams(0.0, 0.0, truth.period[p], truth.t_stall[p])) for p in points]
    )
    values = _measured(
        true,
        ref,
        rng,
        mass0=all_masses[0] == 0,
        runs=runs,
        rpm_se=rpm_se,
        baseline_spread=baseline_spread,
    )
    values["baseline_ref_rpm"] = ref
    values["baseline_ref_rpm_se"] = np.full(points.size, rpm_se / 3 / math.sqrt(moist.size * runs))
    return _targets_dataset(values, moist, all_masses, points, np.arange(1, runs + 1))


def _true_rpm(sim, truth: Truth, masses: dict, moist, all_masses, points) -> np.ndarray:
    """The stand-in's noise-free rpm (moisture, mass, point); NaN off the plan."""
    true = np.full((moist.size, all_masses.size, points.size), np.nan)
    for i, x in enumerate(moist):
        for j, m in enumerate(all_masses):
            if m not in masses.get(x, ()):
                continue
            for k, p in enumerate(points):
                rho = bed_density(
                    truth.bulk_density.get(x, 0.0), m, truth.bulk_mass_exponent.get(x, 0.0)
                )
                prm = SimParams(
                    m, truth.ced[x], truth.period[p], truth.t_stall[p], bulk_density=rho
                )
                true[i, j, k] = sim.steady_rpm(prm)
    return true


def _measured(true, ref, rng, *, mass0, runs, rpm_se, baseline_spread) -> dict:
    """The targets' arrays: *true* (moisture, mass, point) and the reference
    mass-0 line *ref* (point) plus run noise and each day's baseline offset.
    With *mass0* (the first mass is 0) the corrected mass-0 line is *ref* plus noise."""
    shape = (*true.shape, runs)
    offset = rng.normal(0.0, baseline_spread, size=(true.shape[0], 1, runs))  # per day
    rpm = np.clip(true[..., None] + rng.normal(0.0, rpm_se, size=shape), 0.0, None)
    rpm = np.where(np.isnan(true[..., None]), np.nan, rpm)
    se = np.where(np.isnan(rpm), np.nan, rpm_se)
    if mass0:  # the mass-0 line after correction is the reference
        rpm[:, 0, :, :] = ref[None, :, None] + rng.normal(
            0.0, rpm_se / 3, size=(true.shape[0], true.shape[2], runs)
        )
    base = (
        ref[None, :, None]
        + offset
        + rng.normal(0.0, rpm_se / 3, size=(true.shape[0], true.shape[2], runs))
    )
    raw = rpm + (base - ref[None, :, None])[:, None, :, :]
    with np.errstate(invalid="ignore"):
        valid_any = np.isfinite(rpm).any(axis=-1)
        pooled = np.where(valid_any, np.nansum(np.nan_to_num(rpm), axis=-1) / max(runs, 1), np.nan)
    pooled_se = np.where(np.isnan(pooled), np.nan, rpm_se / math.sqrt(runs))
    return {
        "rpm": rpm,
        "rpm_se": se,
        "rpm_raw": raw,
        "pooled_rpm": pooled,
        "pooled_rpm_se": pooled_se,
        "baseline_rpm": base,
        "baseline_rpm_se": np.full(base.shape, rpm_se / 3),
    }


_RPM_DIMS = ("moisture", "mass", "point", "run")
#: the variables of the targets: name -> (dims, long_name); all in [1/min]
_TARGETS = {
    "rpm": (_RPM_DIMS, "baseline-corrected trendline rpm"),
    "rpm_se": (_RPM_DIMS, "standard error of rpm"),
    "rpm_raw": (_RPM_DIMS, "uncorrected trendline rpm"),
    "pooled_rpm": (_RPM_DIMS[:3], "corrected rpm pooled over runs"),
    "pooled_rpm_se": (_RPM_DIMS[:3], "standard error of pooled_rpm"),
    "baseline_rpm": (("moisture", "point", "run"), "each run's mass-0 line"),
    "baseline_rpm_se": (("moisture", "point", "run"), "standard error of baseline_rpm"),
    "baseline_ref_rpm": (("point",), "pooled mass-0 line"),
    "baseline_ref_rpm_se": (("point",), "standard error of baseline_ref_rpm"),
}


def _targets_dataset(values: dict, moist, all_masses, points, run):
    """The targets Dataset from the arrays of :func:`_measured`, with units."""
    import xarray as xr

    data = {
        name: (dims, values[name], {"units": "1/min", "long_name": long_name})
        for name, (dims, long_name) in _TARGETS.items()
    }
    valid = ~np.isnan(values["rpm"])
    data["valid"] = (_RPM_DIMS, valid, {"long_name": "a valid trendline exists"})
    return xr.Dataset(
        data,
        coords={
            "moisture": (
                "moisture",
                moist,
                {"units": "percent", "long_name": "moisture content, wet basis"},
            ),
            "mass": (
                "mass",
                all_masses,
                {"units": "kg", "long_name": "added mass of sand in the drum"},
            ),
            "point": ("point", points, {"units": "kPa", "long_name": "calibration pressure point"}),
            "run": (
                "run",
                run,
                {"units": "1", "long_name": "run (repeat of the whole experiment, one day)"},
            ),
        },
        attrs={"source": "sandcal.standin.make_targets (synthetic, known answer)"},
    )
