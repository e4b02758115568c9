"""``fit_trendlines``: regimes, OLS and York lines, baselines and pooled lines.

See ``docs/fit.md`` for the rules in words.
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import xarray as xr

from .. import gauge, schema
from ..errors import InputError
from . import spec as S
from .lines import line_value_var, ols_lines, step_stats, york_lines

log = logging.getLogger(__name__)

#: The study's lowest accepted R² of a trendline.
R2_MIN = 0.915
#: A mass > 0 step within this many standard deviations of its run's initial-state
#: line counts as free rotation.
FREE_K = 3.0
#: Fewest distinct pressure steps of a line.
MIN_POINTS = 3
#: Confidence level of the stored intervals.
CONFIDENCE = 0.95

LINE_DIMS = schema.LINE_DIMS


def _nanmean(a, axis):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(a, axis=axis)


def _nansd(a, axis):
    n = np.isfinite(a).sum(axis=axis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sd = np.nanstd(a, axis=axis, ddof=1)
    return np.where(n >= 2, sd, np.nan)


def _nanrange(a, axis):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmax(a, axis=axis) - np.nanmin(a, axis=axis)


def _session_mean(v, w):
    """dof-weighted mean of a line quantity over the masses of each (moisture, run)."""
    ok = np.isfinite(v) & (w > 0)
    ws = np.where(ok, w, 0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, v * w, 0.0).sum(axis=1) / ws


def _session_pressure_sd(ols, st):
    """Pressure scatter [kPa] per (moisture, run) that explains the step scatter of its lines.

    Per line ``(s^2 - s_w^2) / (n b^2)``, ``s^2`` its step-level scale, ``s_w`` its
    repeat scatter, ``n`` readings per step, ``b`` its slope; pooled, weighted by
    the degrees of freedom, over the lines of the session.
    """
    K = np.maximum(ols["n_steps"], 1)
    nbar = ols["n_readings"] / K
    s2 = ols["scale"]
    sw2 = np.where(np.isfinite(ols["within_sd"]), ols["within_sd"] ** 2, 0.0)
    b2 = ols["slope"] ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        sp2 = np.where(b2 > 1e-8, np.maximum(s2 - sw2, 0.0) / (nbar * b2), np.nan)
    return np.sqrt(_session_mean(sp2, ols["dof"]))


def fit_trendlines(
    ds: xr.Dataset,
    *,
    r2_min: float = R2_MIN,
    free_k: float = FREE_K,
    min_points: int = MIN_POINTS,
    confidence: float = CONFIDENCE,
) -> xr.Dataset:
    """Fit one rpm-vs-pressure line per (moisture, mass, run) and correct baselines.

    Parameters
    ----------
    ds : xarray.Dataset
        The experiments dataset: ``rpm(moisture, mass, pressure, run, repeat)``
        [1/min] and ``pressure_error(moisture, run)`` [kPa], with a ``mass = 0``
        (initial state) step in every run.
    r2_min : float
        Lines with R² below it are flagged in ``r2_low`` (none is dropped).
    free_k : float
        Free-rotation tolerance in standard deviations of the initial-state line.
    min_points : int
        Fewest distinct pressure steps a line needs; lines with fewer are
        flagged ``too_few_points`` and get NaN coefficients.
    confidence : float
        Level of the stored confidence intervals.

    Returns
    -------
    xarray.Dataset
        ``slope``, ``intercept``, ``r2`` (moisture, mass, run) and everything in
        :data:`sandcal.fit.spec.TRENDLINES_ALL`, annotated with units.

    Notes
    -----
    Regimes per step (see ``docs/fit.md``): *stalled* when at least half the
    readings are 0; *initial state* every turning step at mass 0; *free
    rotation* a turning step at mass > 0 whose mean lies within
    ``max(free_k * sqrt(s^2 + se^2), |b0| * pressure_error)`` of the run's own
    mass-0 line (``s`` the line's step scatter, ``se`` its prediction error,
    ``b0`` its slope) *and* every turning step above it in pressure does too;
    *contact* every other turning step at mass > 0. Lines are fitted to the
    contact (mass > 0) or initial-state (mass 0) readings.

    Baseline correction: ``rpm - B_run(p) + B_ref(p)``, ``B_run`` the run's
    mass-0 line, ``B_ref`` the mean of all valid mass-0 lines.
    """
    ds, x, y, i0, pressure_error = _experiment_arrays(ds)
    masses = ds[schema.MASS].values.astype(float)
    steps = _regimes(x, y, masses, i0, pressure_error, free_k=free_k, min_points=min_points)
    ols, york, session = _lines(x, y, steps, pressure_error, min_points=min_points)
    status = _line_status(ols, york, steps, min_points=min_points)
    okl = status == S.OK
    r2_low = okl & (ols["r2"] < r2_min)
    base = _baselines(x, ols, okl, i0)
    fitted = ols["intercept"][..., None] + ols["slope"][..., None] * x  # (M, A, R, P)
    fitted_c = base["ia"][..., None] + base["sb"][..., None] * x
    data = {
        **_line_vars(ols, york, status, r2_low, confidence),
        **_step_vars(y, steps, session, base),
        **_corrected_vars(ols, base, fitted, fitted_c),
        **_pooled_vars(ols, base, fitted, fitted_c),
        **_baseline_vars(base),
    }
    coords = {d: ds[d] for d in schema.EXPERIMENT_DIMS}
    out = xr.Dataset(data, coords=coords).transpose(*schema.EXPERIMENT_DIMS)
    # carry the session metadata along
    for name in ("pressure_error", "session_date", "ambient_temperature", "source_folder"):
        if name in ds:
            out[name] = ds[name]
    settings = dict(r2_min=r2_min, free_k=free_k, min_points=min_points, confidence=confidence)
    _annotate(out, baseline_runs=base["nB"], **settings)
    n_ok = int(okl.sum())
    log.info("fitted %d of %d lines (%d below R2 %.3f)", n_ok, okl.size, int(r2_low.sum()), r2_min)
    return out


def _experiment_arrays(ds: xr.Dataset):
    """Check *ds* and take out its arrays, sorted by pressure.

    Returns ``(ds, x, y, i0, pressure_error)``: pressures ``x`` (P,) [kPa],
    readings ``y`` (M, A, R, P, repeat) [1/min], the index ``i0`` of mass 0 and
    ``pressure_error`` (M, R) [kPa] (zeros, with a warning, when *ds* has none).
    """
    if "rpm" not in ds.variables:
        raise InputError("no variable 'rpm' in the experiments dataset")
    for d in schema.EXPERIMENT_DIMS:
        if d not in ds["rpm"].dims:
            raise InputError(f"'rpm' has no dimension '{d}'", value=tuple(ds["rpm"].dims))
    ds = ds.sortby(schema.PRESSURE)
    masses = ds[schema.MASS].values.astype(float)
    i0 = np.flatnonzero(masses == 0)
    if i0.size == 0:
        raise InputError(
            "no mass 0 (initial state) steps: the baseline needs them", value=list(masses)
        )
    i0 = int(i0[0])
    x = ds[schema.PRESSURE].values.astype(float)
    y = (
        ds["rpm"]
        .transpose(schema.MOISTURE, schema.MASS, schema.RUN, schema.PRESSURE, schema.REPEAT)
        .values.astype(float)
    )
    M, A, R, P, _ = y.shape
    if "pressure_error" in ds:
        pressure_error = (
            ds["pressure_error"].transpose(schema.MOISTURE, schema.RUN).values.astype(float)
        )
    else:
        log.warning("no pressure_error in the dataset: the York fit takes the pressure as exact")
        pressure_error = np.zeros((M, R))
    return ds, x, y, i0, pressure_error


def _regimes(x, y, masses, i0, pressure_error, *, free_k, min_points) -> dict:
    """The regime of every step (M, A, R, P), against the run's own initial-state line.

    Returns a dict of the step masks (``stalled``, ``turning``, ``free``,
    ``contact``, ``initial``), ``turn_read`` (the non-zero readings of turning
    steps), ``nfin`` (finite readings per step), ``st_turn`` (step statistics of
    the turning readings), ``tol`` (the free-rotation tolerance [1/min]) and
    ``regime`` (the :data:`sandcal.fit.spec.REGIME_MEANINGS` codes).
    """
    # --- step classes that need no line -----------------------------------
    fin = np.isfinite(y)
    nfin = fin.sum(-1)
    nzero = (fin & (y == 0)).sum(-1)
    stalled = (nfin > 0) & (2 * nzero >= nfin)
    turning = (nfin > 0) & ~stalled
    turn_read = fin & (y != 0) & turning[..., None]
    st_turn = step_stats(y, turn_read)

    # --- the run's own initial-state lines ------------------------------------
    base = ols_lines(x, step_stats(y[:, i0], turn_read[:, i0]), min_steps=min_points)
    a0, b0 = base["intercept"], base["slope"]  # (M, R)
    B = a0[..., None] + b0[..., None] * x  # (M, R, P)
    varB = line_value_var(
        x, base["var_intercept"][..., None], base["var_slope"][..., None], base["cov"][..., None]
    )
    # statistical: k sd of (step mean - fitted line); physical: the bounded gauge
    # error moves a step by at most |b0| * pressure_error, plus k sd of noise
    with np.errstate(invalid="ignore", divide="ignore"):
        noise = base["within_sd"][:, None, :, None] ** 2 / st_turn.n  # (M, A, R, P)
    tol_stat = free_k * np.sqrt(base["resid_sd"][..., None] ** 2 + varB)  # (M, R, P)
    tol = np.fmax(
        tol_stat[:, None],
        (np.abs(b0) * pressure_error)[:, None, :, None]
        + free_k * np.sqrt(varB[:, None] + np.nan_to_num(noise)),
    )  # (M, A, R, P)
    with np.errstate(invalid="ignore"):
        cand = turning & (np.abs(st_turn.mean - B[:, None]) <= tol)
    off = turning & ~cand
    off_above = np.flip(np.cumsum(np.flip(off, -1), -1), -1) > 0  # any off-line at >= p
    heavy = (masses > 0)[None, :, None, None]
    free = cand & ~off_above & heavy
    contact = turning & ~free & heavy
    initial = turning & ~heavy

    regime = np.full(turning.shape, S.NO_READING, np.int8)
    regime[stalled] = S.STALLED
    regime[free] = S.FREE
    regime[contact] = S.CONTACT
    regime[initial] = S.INITIAL
    return {
        "nfin": nfin,
        "stalled": stalled,
        "turning": turning,
        "turn_read": turn_read,
        "st_turn": st_turn,
        "tol": tol,
        "free": free,
        "contact": contact,
        "initial": initial,
        "regime": regime,
    }


def _lines(x, y, steps: dict, pressure_error, *, min_points):
    """OLS and York lines on the contact (mass > 0) or initial-state (mass 0) readings.

    Returns ``(ols, york, session)``; *session* holds the (M, R) pressure sd
    of the gauge (``pressure_sd``) and the one pooled from the step scatter
    (``pressure_sd_fit``) [kPa].
    """
    use = steps["turn_read"] & (steps["contact"] | steps["initial"])[..., None]
    st = step_stats(y, use)
    pressure_sd = gauge.pressure_sd(pressure_error)  # (M, R)
    ols = ols_lines(x, st, min_steps=min_points)
    york = york_lines(x, st, pressure_sd[:, None, :], min_steps=min_points)
    # A 3- or 4-step line can fit by luck far better than its errors allow. The
    # scatter of a step about its line is pooled over all lines of the session
    # (same gauge, same day), as a pressure scatter, and no line's scale is
    # taken below it; the same for the York reduced chi-square.
    sp_fit = _session_pressure_sd(ols, st)  # (M, R)
    ols = ols_lines(x, st, min_steps=min_points, pressure_sd=sp_fit[:, None, :])
    chi2_s = _session_mean(york["chi2_reduced"], ols["dof"])  # (M, R)
    k2 = np.fmax(york["chi2_reduced"], chi2_s[:, None, :])
    for v in ("var_intercept", "var_slope", "cov"):
        york[v] = york[v + "_model"] * k2
    return ols, york, {"pressure_sd": pressure_sd, "pressure_sd_fit": sp_fit}


def _line_status(ols: dict, york: dict, steps: dict, *, min_points) -> np.ndarray:
    """The status code of every line (M, A, R); sets the float results of
    *ols* and *york* to NaN, in place, wherever it is not ``OK``."""
    nfin, turning, free = steps["nfin"], steps["turning"], steps["free"]
    status = np.full(ols["slope"].shape, S.OK, np.int8)
    has_data = nfin.sum(-1) > 0
    n_contact_steps = (steps["contact"] | steps["initial"]).sum(-1)
    status[ols["n_steps"] < min_points] = S.TOO_FEW
    status[(n_contact_steps == 0) & free.any(-1)] = S.FREE_LINE
    status[(n_contact_steps == 0) & ~turning.any(-1) & has_data] = S.STALLED_LINE
    status[~has_data] = S.NO_DATA
    status[(status == S.OK) & ~np.isfinite(ols["slope"])] = S.TOO_FEW
    okl = status == S.OK
    for d in (ols, york):
        for k, v in d.items():
            if isinstance(v, np.ndarray) and v.dtype.kind == "f" and v.shape == okl.shape:
                d[k] = np.where(okl, v, np.nan)
    return status


def _baselines(x, ols: dict, okl, i0) -> dict:
    """Each run's mass-0 line, their mean (the reference) and the corrected lines.

    Corrected line ``c = L - B_run + B_ref``; its variance counts ``B_run``
    inside ``B_ref``. At mass 0 the corrected line is the reference itself.
    """
    bvalid = okl[:, i0]  # (M, R)
    nB = int(bvalid.sum())
    if nB == 0:
        log.warning("no valid initial-state line: no baseline correction")
    ba, bb = ols["intercept"][:, i0], ols["slope"][:, i0]
    bva, bvb, bcv = ols["var_intercept"][:, i0], ols["var_slope"][:, i0], ols["cov"][:, i0]
    with np.errstate(invalid="ignore", divide="ignore"):
        ref_a = np.nansum(np.where(bvalid, ba, np.nan)) / nB if nB else np.nan
        ref_b = np.nansum(np.where(bvalid, bb, np.nan)) / nB if nB else np.nan
        ref_va = np.nansum(np.where(bvalid, bva, 0)) / nB**2 if nB else np.nan
        ref_vb = np.nansum(np.where(bvalid, bvb, 0)) / nB**2 if nB else np.nan
        ref_cv = np.nansum(np.where(bvalid, bcv, 0)) / nB**2 if nB else np.nan
    Bfit = ba[..., None] + bb[..., None] * x  # (M, R, P)
    Bref = ref_a + ref_b * x  # (P,)

    # corrected lines: c = L - B_run + B_ref; variance with B_run inside B_ref
    c_self = np.where(bvalid, 1.0 - 1.0 / max(nB, 1), 1.0)  # (M, R)

    def corr_var(vL, vB, vsum):
        other = vsum - np.where(bvalid, vB, 0.0)
        return vL + (c_self**2 * vB + other / max(nB, 1) ** 2)[:, None, :]

    sum_va = ref_va * nB**2
    sum_vb = ref_vb * nB**2
    sum_cv = ref_cv * nB**2
    ia = ols["intercept"] - ba[:, None, :] + ref_a
    sb = ols["slope"] - bb[:, None, :] + ref_b
    var_ia = corr_var(ols["var_intercept"], bva, sum_va)
    var_sb = corr_var(ols["var_slope"], bvb, sum_vb)
    cov_c = corr_var(ols["cov"], bcv, sum_cv)
    # at mass 0 the corrected line is the reference itself
    ia[:, i0] = np.where(okl[:, i0], ref_a, np.nan)
    sb[:, i0] = np.where(okl[:, i0], ref_b, np.nan)
    var_ia[:, i0] = np.where(okl[:, i0], ref_va, np.nan)
    var_sb[:, i0] = np.where(okl[:, i0], ref_vb, np.nan)
    cov_c[:, i0] = np.where(okl[:, i0], ref_cv, np.nan)
    return {
        "bvalid": bvalid,
        "nB": nB,
        "ba": ba,
        "bb": bb,
        "bva": bva,
        "bvb": bvb,
        "bcv": bcv,
        "ref_a": ref_a,
        "ref_b": ref_b,
        "ref_va": ref_va,
        "ref_vb": ref_vb,
        "ref_cv": ref_cv,
        "Bfit": Bfit,
        "Bref": Bref,
        "ia": ia,
        "sb": sb,
        "var_ia": var_ia,
        "var_sb": var_sb,
        "cov_c": cov_c,
    }


_DIMS_B = (schema.MOISTURE, schema.RUN)
_DIMS_STEP = (schema.MOISTURE, schema.MASS, schema.RUN, schema.PRESSURE)
_DIMS_READ = (schema.MOISTURE, schema.MASS, schema.RUN, schema.PRESSURE, schema.REPEAT)
_DIMS_P = (schema.MOISTURE, schema.MASS, schema.PRESSURE)
_DIMS_MA = (schema.MOISTURE, schema.MASS)


def _line_vars(ols: dict, york: dict, status, r2_low, confidence) -> dict:
    """The variables of each line (moisture, mass, run): OLS, its intervals, York."""
    from scipy import stats

    with np.errstate(invalid="ignore"):
        tq = stats.t.ppf(0.5 + confidence / 2.0, np.where(ols["dof"] > 0, ols["dof"], np.nan))
    se_a = np.sqrt(ols["var_intercept"])
    se_b = np.sqrt(ols["var_slope"])
    dims_l = LINE_DIMS
    return {
        "slope": (dims_l, ols["slope"]),
        "intercept": (dims_l, ols["intercept"]),
        "r2": (dims_l, ols["r2"]),
        "intercept_se": (dims_l, se_a),
        "slope_se": (dims_l, se_b),
        "slope_intercept_cov": (dims_l, ols["cov"]),
        "intercept_se_iid": (dims_l, np.sqrt(ols["var_intercept_iid"])),
        "slope_se_iid": (dims_l, np.sqrt(ols["var_slope_iid"])),
        "slope_intercept_cov_iid": (dims_l, ols["cov_iid"]),
        "intercept_ci_low": (dims_l, ols["intercept"] - tq * se_a),
        "intercept_ci_high": (dims_l, ols["intercept"] + tq * se_a),
        "slope_ci_low": (dims_l, ols["slope"] - tq * se_b),
        "slope_ci_high": (dims_l, ols["slope"] + tq * se_b),
        "dof": (dims_l, ols["dof"].astype(np.int32)),
        "n_readings": (dims_l, ols["n_readings"].astype(np.int32)),
        "n_steps": (dims_l, ols["n_steps"].astype(np.int32)),
        "resid_sd": (dims_l, ols["resid_sd"]),
        "step_scale": (dims_l, ols["scale"]),
        "within_sd": (dims_l, ols["within_sd"]),
        "line_status": (dims_l, status),
        "r2_low": (dims_l, r2_low.astype(np.int8)),
        "odr_intercept": (dims_l, york["intercept"]),
        "odr_slope": (dims_l, york["slope"]),
        "odr_intercept_se": (dims_l, np.sqrt(york["var_intercept"])),
        "odr_slope_se": (dims_l, np.sqrt(york["var_slope"])),
        "odr_slope_intercept_cov": (dims_l, york["cov"]),
        "odr_chi2_reduced": (dims_l, york["chi2_reduced"]),
        "odr_converged": (dims_l, york["converged"].astype(np.int8)),
    }


def _step_vars(y, steps: dict, session: dict, base: dict) -> dict:
    """The session's pressure sd, each step's regime and each reading, raw and corrected."""
    # per-reading corrections (a stalled reading stays 0)
    Bfit = base["Bfit"]
    shift = (base["Bref"] - Bfit)[:, None, :, :, None]  # (M, 1, R, P, 1)
    rpm_corr = np.where(y == 0, 0.0, y + shift)
    rpm_drop = Bfit[:, None, :, :, None] - y
    return {
        "pressure_sd": (_DIMS_B, session["pressure_sd"]),
        "pressure_sd_fit": (_DIMS_B, session["pressure_sd_fit"]),
        "regime": (_DIMS_STEP, steps["regime"]),
        "step_mean_rpm": (_DIMS_STEP, steps["st_turn"].mean),
        "free_tolerance": (_DIMS_STEP, steps["tol"]),
        "rpm": (_DIMS_READ, y),
        "rpm_corrected": (_DIMS_READ, rpm_corr),
        "rpm_drop": (_DIMS_READ, rpm_drop),
    }


def _corrected_vars(ols: dict, base: dict, fitted, fitted_c) -> dict:
    """The fitted rpm of each line and its baseline-corrected twin."""
    dims_l = LINE_DIMS
    return {
        "fitted_rpm": (_DIMS_STEP, fitted),
        "fitted_rpm_corrected": (_DIMS_STEP, fitted_c),
        "intercept_corrected": (dims_l, base["ia"]),
        "slope_corrected": (dims_l, base["sb"]),
        "intercept_corrected_se": (dims_l, np.sqrt(base["var_ia"])),
        "slope_corrected_se": (dims_l, np.sqrt(base["var_sb"])),
        "slope_intercept_corrected_cov": (dims_l, base["cov_c"]),
        "drop_intercept": (dims_l, base["ba"][:, None, :] - ols["intercept"]),
        "drop_slope": (dims_l, base["bb"][:, None, :] - ols["slope"]),
    }


def _pooled_vars(ols: dict, base: dict, fitted, fitted_c) -> dict:
    """The lines pooled over runs (moisture, mass), raw and corrected."""
    return {
        "pooled_intercept": (_DIMS_MA, _nanmean(ols["intercept"], -1)),
        "pooled_slope": (_DIMS_MA, _nanmean(ols["slope"], -1)),
        "pooled_intercept_sd": (_DIMS_MA, _nansd(ols["intercept"], -1)),
        "pooled_slope_sd": (_DIMS_MA, _nansd(ols["slope"], -1)),
        "pooled_n_runs": (_DIMS_MA, np.isfinite(ols["slope"]).sum(-1).astype(np.int32)),
        "pooled_rpm": (_DIMS_P, _nanmean(fitted, 2)),
        "pooled_rpm_sd": (_DIMS_P, _nansd(fitted, 2)),
        "pooled_intercept_corrected": (_DIMS_MA, _nanmean(base["ia"], -1)),
        "pooled_slope_corrected": (_DIMS_MA, _nanmean(base["sb"], -1)),
        "pooled_rpm_corrected": (_DIMS_P, _nanmean(fitted_c, 2)),
        "pooled_rpm_corrected_sd": (_DIMS_P, _nansd(fitted_c, 2)),
    }


def _baseline_vars(base: dict) -> dict:
    """Each run's mass-0 line, the reference line and their spread."""
    bvalid, ba, bb, Bfit = base["bvalid"], base["ba"], base["bb"], base["Bfit"]
    Bv = np.where(bvalid[..., None], Bfit, np.nan)
    Bflat = Bv.reshape(-1, Bfit.shape[-1])
    return {
        "baseline_intercept": (_DIMS_B, ba),
        "baseline_slope": (_DIMS_B, bb),
        "baseline_intercept_se": (_DIMS_B, np.sqrt(base["bva"])),
        "baseline_slope_se": (_DIMS_B, np.sqrt(base["bvb"])),
        "baseline_cov": (_DIMS_B, base["bcv"]),
        "baseline_valid": (_DIMS_B, bvalid.astype(np.int8)),
        "baseline_rpm": ((schema.MOISTURE, schema.RUN, schema.PRESSURE), Bfit),
        "baseline_ref_intercept": ((), base["ref_a"]),
        "baseline_ref_slope": ((), base["ref_b"]),
        "baseline_ref_intercept_se": ((), np.sqrt(base["ref_va"])),
        "baseline_ref_slope_se": ((), np.sqrt(base["ref_vb"])),
        "baseline_ref_cov": ((), base["ref_cv"]),
        "baseline_ref_rpm": ((schema.PRESSURE,), base["Bref"]),
        "baseline_spread_rpm": ((schema.PRESSURE,), _nansd(Bflat, 0)),
        "baseline_range_rpm": ((schema.PRESSURE,), _nanrange(Bflat, 0)),
        "baseline_run_range_rpm": ((schema.MOISTURE, schema.PRESSURE), _nanrange(Bv, 1)),
        "baseline_intercept_sd": ((), _nansd(np.where(bvalid, ba, np.nan).ravel(), 0)),
        "baseline_slope_sd": ((), _nansd(np.where(bvalid, bb, np.nan).ravel(), 0)),
    }


def _annotate(out: xr.Dataset, *, r2_min, free_k, min_points, confidence, baseline_runs) -> None:
    """Units, long names, flag meanings and the fit's settings, in place."""
    schema.annotate(out, S.TRENDLINES_ALL)
    for name, var in schema.EXPERIMENTS.items():
        if name in out and name != "rpm":
            out[name].attrs.update(
                {"long_name": var.long_name}, **({"units": var.units} if var.units else {})
            )
    out["regime"].attrs.update(
        flag_values=np.array(list(S.REGIME_MEANINGS), np.int8),
        flag_meanings=" ".join(S.REGIME_MEANINGS.values()),
    )
    out["line_status"].attrs.update(
        flag_values=np.array(list(S.STATUS_MEANINGS), np.int8),
        flag_meanings=" ".join(S.STATUS_MEANINGS.values()),
    )
    for name in ("r2_low", "odr_converged", "baseline_valid"):
        out[name].attrs.update(flag_values=np.array([0, 1], np.int8), flag_meanings="no yes")
    for name in ("intercept_ci_low", "intercept_ci_high", "slope_ci_low", "slope_ci_high"):
        out[name].attrs["confidence_level"] = confidence
    out.attrs.update(
        product="sandcal trendlines",
        r2_min=float(r2_min),
        free_k=float(free_k),
        min_points=int(min_points),
        confidence=float(confidence),
        baseline_runs=int(baseline_runs),
        estimators=(
            "OLS on every reading of the fitted steps (covariance from the step means, "
            "scale never below the session's pooled step scatter pressure_sd_fit; "
            "slope_se_iid takes readings as independent); York (2004) errors-in-variables "
            "line on the step means, pressure sd = pressure_error/sqrt(3), errors scaled by "
            "the larger of the line's and the session's reduced chi-square"
        ),
        baseline_correction=(
            "rpm - baseline_run(p) + baseline_ref(p); baseline_ref = mean of valid mass-0 lines"
        ),
    )
