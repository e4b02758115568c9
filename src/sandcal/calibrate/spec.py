"""Names, dimensions, units and long names of every variable of
``processed/calibration.nc``: the table that :func:`sandcal.calibrate.result.assemble`
fills (as ``sandcal/fit/spec.py`` is for ``trendlines.nc``).

Variable names that start with ``study_`` hold the study's own values (its
Table 8 and Tables 5-7), for comparison.
"""

from __future__ import annotations

from ..schema import MASS, MOISTURE, RPM_UNITS, RUN, Var
from .uncertainty import MAPPED, coef_units

POINT = "point"
SIM = "sim"
#: ``model_sim_key`` of a model value that is the corrected surrogate's, not a run
#: (a multi-fidelity calibration, :mod:`sandcal.calibrate.multifidelity`)
SURROGATE_KEY = "surrogate"
COEF = "coef"
PT = (POINT,)
MO = (MOISTURE,)
TABLE = (MOISTURE, MASS, POINT)
SESSION = (MOISTURE, POINT, RUN)

COORDS: dict[str, Var] = {
    POINT: Var("kPa", "calibration pressure point", PT),
    MOISTURE: Var("percent", "moisture content, wet basis", MO),
    MASS: Var("kg", "added mass of sand in the drum", (MASS,)),
    RUN: Var("1", "run (repeat of the whole experiment, one day)", (RUN,)),
    SIM: Var("1", "simulation index", (SIM,)),
    COEF: Var("", "coefficient of a mapping (see its formula)", (COEF,)),
}

#: The calibrated parameters, the model-vs-experiment table and the study's values.
RESULT: dict[str, Var] = {
    "period": Var("s", "drive period of rotation (pooled baseline)", PT),
    "period_se": Var("s", "standard error of period", PT),
    "t_stall": Var("N m", "motor stall torque", PT),
    "t_stall_se": Var("N m", "standard error of t_stall", PT),
    "friction_coefficient": Var(
        "N m s", "bearing friction coefficient c (friction torque c*omega)", PT
    ),
    "ced": Var("J/m^3", "cohesion energy density (SJKR)", MO),
    "ced_se": Var("J/m^3", "standard error of ced", MO),
    "ced_upper_95": Var(
        "J/m^3",
        "one-sided 95 % upper limit of ced where ced lies at 0 (no cohesion improves the "
        "fit; profile of the stage-3 objective); NaN elsewhere",
        MO,
    ),
    "bulk_density": Var(
        "kg m-3",
        "bulk density of the sand in the drum (calibrated where bulk_density_calibrated, "
        "else the input; 0: the simulator's default)",
        MO,
    ),
    "bulk_density_se": Var("kg m-3", "standard error of bulk_density (0 where it is an input)", MO),
    "bulk_density_prior": Var(
        "kg m-3", "input bulk density (labdata): the prior centre where it is calibrated", MO
    ),
    "bulk_density_calibrated": Var("1", "1 where bulk_density is calibrated", MO),
    "bulk_density_mass_exponent": Var(
        "1",
        "the bed's mass law (input): a bed of mass m stands at the density "
        "bulk_density (m / 10 kg)^bulk_density_mass_exponent; 0: one density at every mass",
        MO,
    ),
    "period_run": Var(
        "s",
        "drive period from run r's baseline (mean over the moistures' sessions of run r)",
        (POINT, RUN),
    ),
    "period_run_se": Var("s", "standard error of period_run", (POINT, RUN)),
    "period_run_spread": Var("s", "standard deviation of period_run over runs", PT),
    "period_session": Var(
        "s", "drive period from each session's (moisture, run) own no-sand baseline", SESSION
    ),
    "period_session_se": Var("s", "standard error of period_session", SESSION),
    "period_session_spread": Var("s", "standard deviation of period_session over sessions", PT),
    "baseline_ref_rpm": Var(RPM_UNITS, "pooled no-sand target rpm", PT),
    "experiment_rpm": Var(
        RPM_UNITS, "baseline-corrected experimental rpm (trendline, pooled over runs)", TABLE
    ),
    "experiment_rpm_se": Var(RPM_UNITS, "standard error of experiment_rpm", TABLE),
    "model_rpm": Var(RPM_UNITS, "simulated steady rpm at the calibrated parameters", TABLE),
    "model_rpm_se": Var(RPM_UNITS, "standard error of model_rpm", TABLE),
    "model_beds": Var("1", "number of bed seeds whose mean steady rpm is model_rpm", TABLE),
    "difference": Var(RPM_UNITS, "model minus experiment", TABLE),
    "model_drift": Var(
        RPM_UNITS,
        "surrogate-estimated change of model_rpm from the simulated to the final parameters",
        TABLE,
    ),
    "model_sim_key": Var("", "cache key of the simulation behind model_rpm", TABLE),
    "study_period": Var("s", "period of rotation used in the report (fix move, LIGGGHTS)", PT),
    "study_ced": Var("J/m^3", "CED used in the report", MO),
}

#: Every simulation used, one entry per run along ``sim``.
SIMULATIONS: dict[str, Var] = {
    "sim_key": Var("", "cache key (sha256 of inputs and simulator identity)", (SIM,)),
    "sim_mass": Var("kg", "added mass", (SIM,)),
    "sim_ced": Var("J/m^3", "cohesion energy density", (SIM,)),
    "sim_period": Var("s", "drive period", (SIM,)),
    "sim_t_stall": Var("N m", "stall torque", (SIM,)),
    "sim_seed": Var("1", "bed seed", (SIM,)),
    "sim_bulk_density": Var(
        "kg m-3", "bulk density of the bed (0: the simulator's default)", (SIM,)
    ),
    "sim_dt_scale": Var("1", "time-step multiplier", (SIM,)),
    "sim_rpm": Var(RPM_UNITS, "steady rpm", (SIM,)),
    "sim_rpm_se": Var(RPM_UNITS, "standard error of the steady rpm", (SIM,)),
    "sim_sand_torque": Var("N m", "mean resistance torque of the sand on the impeller", (SIM,)),
    "sim_steady": Var("1", "1 where a steady state was reached", (SIM,)),
    "sim_status": Var("", "ok or failed", (SIM,)),
    "sim_reason": Var("", "why the run failed", (SIM,)),
    "sim_stage": Var("", "calibration phase that requested the run", (SIM,)),
    "sim_cached": Var("1", "1 where the result came from the run cache", (SIM,)),
    "sim_retry_of": Var("", "key of the failed run this one retries", (SIM,)),
    "sim_targets": Var(
        "", "target points the run was made for, 'moisture:mass:point' joined by ';'", (SIM,)
    ),
}


def mapping_coords(name: str) -> dict[str, Var]:
    """The model coordinate of the mappings of *name* (period, t_stall or ced)."""
    dim = f"{name}_model"
    return {dim: Var("", f"model of the {name} mapping (see {name}_fit_formula)", (dim,))}


def mapping_vars(name: str) -> dict[str, Var]:
    """The fitted mappings of *name*: coefficients, their errors, AIC and formula."""
    dim = f"{name}_model"
    units = coef_units(name)
    return {
        f"{name}_fit_coef": Var(units, f"coefficients of the {name} mapping", (dim, COEF)),
        f"{name}_fit_coef_se": Var(units, f"standard errors of {name}_fit_coef", (dim, COEF)),
        f"{name}_fit_aic": Var("1", f"AIC (chi2 + 2k) of the {name} mapping", (dim,)),
        f"{name}_fit_formula": Var("", "formula (x: pressure [kPa] or moisture [percent])", (dim,)),
    }


#: Every variable of calibration.nc (coordinates apart), in the file's order.
CALIBRATION: dict[str, Var] = {
    **RESULT,
    **SIMULATIONS,
    **{k: v for name in MAPPED for k, v in mapping_vars(name).items()},
}
