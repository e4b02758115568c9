"""Names, dimensions and units of every variable that ``sandcal fit`` writes.

``slope``, ``intercept`` and ``r2`` (the part later stages rely on) come from
:data:`sandcal.schema.TRENDLINES`; the rest is described here.
"""

from __future__ import annotations

from ..schema import MASS, MOISTURE, PRESSURE, REPEAT, RPM_UNITS, RUN, TRENDLINES, Var

L = (MOISTURE, MASS, RUN)
P = (MOISTURE, MASS, PRESSURE)
B = (MOISTURE, RUN)
STEP = (MOISTURE, MASS, PRESSURE, RUN)
READ = (MOISTURE, MASS, PRESSURE, RUN, REPEAT)
SL = "1/min/kPa"

#: Regime classes stored per step in ``regime`` (CF flag_values / flag_meanings).
NO_READING, STALLED, FREE, CONTACT, INITIAL = -1, 0, 1, 2, 3
REGIME_MEANINGS = {
    NO_READING: "no_reading",
    STALLED: "stalled",
    FREE: "free_rotation",
    CONTACT: "contact",
    INITIAL: "initial_state",
}
#: Line status stored per line in ``line_status``.
OK, TOO_FEW, FREE_LINE, STALLED_LINE, NO_DATA = 0, 1, 2, 3, 4
STATUS_MEANINGS = {
    OK: "ok",
    TOO_FEW: "too_few_points",
    FREE_LINE: "free_rotation",
    STALLED_LINE: "stalled",
    NO_DATA: "no_data",
}

TRENDLINES_ALL: dict[str, Var] = {
    **TRENDLINES,
    "intercept_se": Var(RPM_UNITS, "standard error of the OLS intercept (step-level)", L),
    "slope_se": Var(SL, "standard error of the OLS slope (step-level)", L),
    "slope_intercept_cov": Var(
        "1/min2/kPa", "covariance of OLS intercept and slope (step-level)", L
    ),
    "intercept_se_iid": Var(
        RPM_UNITS, "standard error of the OLS intercept, readings taken independent", L
    ),
    "slope_se_iid": Var(SL, "standard error of the OLS slope, readings taken independent", L),
    "slope_intercept_cov_iid": Var(
        "1/min2/kPa", "covariance of OLS intercept and slope, readings taken independent", L
    ),
    "intercept_ci_low": Var(RPM_UNITS, "lower confidence limit of the OLS intercept", L),
    "intercept_ci_high": Var(RPM_UNITS, "upper confidence limit of the OLS intercept", L),
    "slope_ci_low": Var(SL, "lower confidence limit of the OLS slope", L),
    "slope_ci_high": Var(SL, "upper confidence limit of the OLS slope", L),
    "dof": Var("1", "degrees of freedom of the step-level residual (steps - 2)", L),
    "n_readings": Var("1", "readings used in the line", L),
    "n_steps": Var("1", "pressure steps used in the line", L),
    "resid_sd": Var(RPM_UNITS, "scatter of a step mean about the OLS line", L),
    "step_scale": Var(
        "(1/min)2", "residual variance scale of the step-level covariance (WLS on step means)", L
    ),
    "within_sd": Var(RPM_UNITS, "pooled scatter of the repeats within a step", L),
    "line_status": Var("1", "why a line was or was not fitted", L),
    "r2_low": Var("1", "R2 of the line is below r2_min", L),
    "odr_intercept": Var(RPM_UNITS, "errors-in-variables (York) intercept", L),
    "odr_slope": Var(SL, "errors-in-variables (York) slope", L),
    "odr_intercept_se": Var(RPM_UNITS, "standard error of the York intercept", L),
    "odr_slope_se": Var(SL, "standard error of the York slope", L),
    "odr_slope_intercept_cov": Var("1/min2/kPa", "covariance of York intercept and slope", L),
    "odr_chi2_reduced": Var("1", "reduced chi-square (MSWD) of the York line", L),
    "odr_converged": Var("1", "the York iteration converged", L),
    "pressure_sd": Var("kPa", "standard uncertainty of a pressure reading used by the York fit", B),
    "pressure_sd_fit": Var(
        "kPa", "pressure scatter that explains the step scatter of the session's lines", B
    ),
    "regime": Var("1", "regime of the step", STEP),
    "step_mean_rpm": Var(RPM_UNITS, "mean of the turning readings of the step", STEP),
    "free_tolerance": Var(
        RPM_UNITS, "distance from the initial-state line counted as free rotation", STEP
    ),
    "rpm": Var(RPM_UNITS, "shaft speed read by the photo tachometer", READ),
    "rpm_corrected": Var(RPM_UNITS, "rpm corrected to the reference initial state", READ),
    "rpm_drop": Var(RPM_UNITS, "drop of rpm below the run's own initial state", READ),
    "fitted_rpm": Var(
        RPM_UNITS, "OLS trendline rpm at the pressure", (MOISTURE, MASS, PRESSURE, RUN)
    ),
    "fitted_rpm_corrected": Var(
        RPM_UNITS,
        "baseline-corrected trendline rpm at the pressure",
        (MOISTURE, MASS, PRESSURE, RUN),
    ),
    "intercept_corrected": Var(RPM_UNITS, "baseline-corrected intercept", L),
    "slope_corrected": Var(SL, "baseline-corrected slope", L),
    "intercept_corrected_se": Var(RPM_UNITS, "standard error of the corrected intercept", L),
    "slope_corrected_se": Var(SL, "standard error of the corrected slope", L),
    "slope_intercept_corrected_cov": Var(
        "1/min2/kPa", "covariance of corrected intercept and slope", L
    ),
    "drop_intercept": Var(RPM_UNITS, "intercept of the rpm drop line, baseline_run - trendline", L),
    "drop_slope": Var(SL, "slope of the rpm drop line, baseline_run - trendline", L),
    "pooled_intercept": Var(
        RPM_UNITS, "intercept of the line pooled over runs (mean of run lines)", (MOISTURE, MASS)
    ),
    "pooled_slope": Var(
        SL, "slope of the line pooled over runs (mean of run lines)", (MOISTURE, MASS)
    ),
    "pooled_intercept_sd": Var(
        RPM_UNITS, "between-run standard deviation of the intercept", (MOISTURE, MASS)
    ),
    "pooled_slope_sd": Var(SL, "between-run standard deviation of the slope", (MOISTURE, MASS)),
    "pooled_n_runs": Var("1", "runs with a valid line in the pooled line", (MOISTURE, MASS)),
    "pooled_rpm": Var(RPM_UNITS, "pooled trendline rpm at the pressure", P),
    "pooled_rpm_sd": Var(RPM_UNITS, "between-run standard deviation of the trendline rpm", P),
    "pooled_intercept_corrected": Var(
        RPM_UNITS, "pooled baseline-corrected intercept", (MOISTURE, MASS)
    ),
    "pooled_slope_corrected": Var(SL, "pooled baseline-corrected slope", (MOISTURE, MASS)),
    "pooled_rpm_corrected": Var(RPM_UNITS, "pooled baseline-corrected trendline rpm", P),
    "pooled_rpm_corrected_sd": Var(
        RPM_UNITS, "between-run standard deviation of the corrected rpm", P
    ),
    "baseline_intercept": Var(RPM_UNITS, "intercept of the run's initial-state (mass 0) line", B),
    "baseline_slope": Var(SL, "slope of the run's initial-state (mass 0) line", B),
    "baseline_intercept_se": Var(RPM_UNITS, "standard error of the initial-state intercept", B),
    "baseline_slope_se": Var(SL, "standard error of the initial-state slope", B),
    "baseline_cov": Var("1/min2/kPa", "covariance of initial-state intercept and slope", B),
    "baseline_valid": Var("1", "the run's initial-state line enters the reference", B),
    "baseline_rpm": Var(RPM_UNITS, "the run's initial-state rpm", (MOISTURE, PRESSURE, RUN)),
    "baseline_ref_intercept": Var(
        RPM_UNITS, "intercept of the reference initial state (pooled mass-0 line)", ()
    ),
    "baseline_ref_slope": Var(SL, "slope of the reference initial state (pooled mass-0 line)", ()),
    "baseline_ref_intercept_se": Var(RPM_UNITS, "standard error of the reference intercept", ()),
    "baseline_ref_slope_se": Var(SL, "standard error of the reference slope", ()),
    "baseline_ref_cov": Var("1/min2/kPa", "covariance of reference intercept and slope", ()),
    "baseline_ref_rpm": Var(RPM_UNITS, "reference initial-state rpm", (PRESSURE,)),
    "baseline_spread_rpm": Var(
        RPM_UNITS, "standard deviation of the initial states over runs and moistures", (PRESSURE,)
    ),
    "baseline_range_rpm": Var(
        RPM_UNITS, "largest minus smallest initial state over runs and moistures", (PRESSURE,)
    ),
    "baseline_run_range_rpm": Var(
        RPM_UNITS,
        "largest minus smallest initial state over the runs of a moisture",
        (MOISTURE, PRESSURE),
    ),
    "baseline_intercept_sd": Var(RPM_UNITS, "standard deviation of initial-state intercepts", ()),
    "baseline_slope_sd": Var(SL, "standard deviation of initial-state slopes", ()),
}

#: The result of :func:`sandcal.fit.calibration_targets`.
TARGETS: dict[str, Var] = {
    "point": Var("kPa", "pressure point (gauge reading)", ("point",)),
    "rpm": Var(
        RPM_UNITS, "baseline-corrected trendline rpm, 0 at a stall", (MOISTURE, MASS, "point", RUN)
    ),
    "rpm_se": Var(RPM_UNITS, "standard error of rpm", (MOISTURE, MASS, "point", RUN)),
    "rpm_raw": Var(
        RPM_UNITS, "uncorrected trendline rpm, 0 at a stall", (MOISTURE, MASS, "point", RUN)
    ),
    "rpm_raw_se": Var(RPM_UNITS, "standard error of rpm_raw", (MOISTURE, MASS, "point", RUN)),
    "pooled_rpm": Var(
        RPM_UNITS, "baseline-corrected rpm pooled over runs", (MOISTURE, MASS, "point")
    ),
    "pooled_rpm_se": Var(RPM_UNITS, "standard error of pooled_rpm", (MOISTURE, MASS, "point")),
    "pooled_rpm_raw": Var(RPM_UNITS, "uncorrected rpm pooled over runs", (MOISTURE, MASS, "point")),
    "baseline_rpm": Var(RPM_UNITS, "the run's initial-state rpm", (MOISTURE, "point", RUN)),
    "baseline_rpm_se": Var(RPM_UNITS, "standard error of baseline_rpm", (MOISTURE, "point", RUN)),
    "baseline_ref_rpm": Var(RPM_UNITS, "reference initial-state rpm", ("point",)),
    "baseline_ref_rpm_se": Var(RPM_UNITS, "standard error of baseline_ref_rpm", ("point",)),
    "valid": Var("1", "a target exists", (MOISTURE, MASS, "point", RUN)),
    "stalled": Var("1", "the target is a stall (0 rpm)", (MOISTURE, MASS, "point", RUN)),
    "regime": Var(
        "1",
        "regime measured at the point (no_reading if not a measured pressure)",
        (MOISTURE, MASS, "point", RUN),
    ),
}
