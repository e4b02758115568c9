"""Trendlines evaluated at pressure points: calibration targets and the rpm table."""

from __future__ import annotations

import warnings

import numpy as np
import xarray as xr

from .. import schema
from ..errors import InputError
from . import spec as S

_NEEDED = (
    "slope",
    "intercept",
    "slope_se",
    "intercept_se",
    "slope_intercept_cov",
    "line_status",
    "regime",
    "resid_sd",
    "baseline_intercept",
    "baseline_slope",
    "baseline_intercept_se",
    "baseline_slope_se",
    "baseline_cov",
    "baseline_valid",
)


def _points(points) -> xr.DataArray:
    vals = np.atleast_1d(np.asarray(points, dtype=float))
    if vals.ndim != 1 or vals.size == 0 or not np.all(np.isfinite(vals)):
        raise InputError("pressure points must be a non-empty list of numbers", value=points)
    return xr.DataArray(vals, dims="point", coords={"point": vals}, name="point")


def _need(trend):
    missing = [n for n in _NEEDED if n not in trend.variables]
    if missing:
        raise InputError("not a sandcal trendlines dataset: missing " + ", ".join(missing))


def _line(a, b, va, vb, cv, p):
    return a + b * p, va + p * p * vb + 2.0 * p * cv


def _regime_at(trend, p):
    """Measured regime at each point; NO_READING where the point is no measured pressure."""
    reg = trend["regime"].astype(float).reindex({schema.PRESSURE: p.values})
    reg = reg.rename({schema.PRESSURE: "point"}).assign_coords(point=p.values)
    return reg.fillna(S.NO_READING).astype(np.int8)


def _baselines(trend, p):
    bvalid = trend["baseline_valid"].astype(bool)
    nB = int(bvalid.sum())
    Br, vBr = _line(
        trend["baseline_intercept"],
        trend["baseline_slope"],
        trend["baseline_intercept_se"] ** 2,
        trend["baseline_slope_se"] ** 2,
        trend["baseline_cov"],
        p,
    )
    Br = Br.where(bvalid)
    vBr = vBr.where(bvalid)
    if nB:
        Bref = Br.mean([schema.MOISTURE, schema.RUN], skipna=True)
        vsum = vBr.sum([schema.MOISTURE, schema.RUN], skipna=True)
        vref = vsum / nB**2
    else:
        Bref = vref = vsum = xr.full_like(p, np.nan)
    return bvalid, nB, Br, vBr, Bref, vref, vsum


def calibration_targets(trend: xr.Dataset, points) -> xr.Dataset:
    """Baseline-corrected trendline rpm and its uncertainty at pressure *points*.

    Parameters
    ----------
    trend : xarray.Dataset
        The result of :func:`sandcal.fit.fit_trendlines` (``trendlines.nc``).
    points : sequence of float
        Gauge pressures [kPa].

    Returns
    -------
    xarray.Dataset
        Coords ``moisture``, ``mass``, ``point`` [kPa], ``run``; variables
        ``rpm``, ``rpm_se``, ``rpm_raw``, ``rpm_raw_se`` (moisture, mass, point,
        run); ``pooled_rpm``, ``pooled_rpm_se``, ``pooled_rpm_raw`` (moisture,
        mass, point); ``baseline_rpm``, ``baseline_rpm_se`` (moisture, point,
        run); ``baseline_ref_rpm``, ``baseline_ref_rpm_se`` (point); ``valid``,
        ``stalled`` and the measured ``regime`` (moisture, mass, point, run).

    Notes
    -----
    With line :math:`L = a + b p`, the run's initial state :math:`B_r` and the
    reference :math:`B_{ref} = \\frac1{n_B}\\sum_k B_k`,
    ``rpm = L - B_r + B_ref`` and

    .. math::

        \\mathrm{var}\\,L(p) = \\mathrm{var}\\,a + p^2\\,\\mathrm{var}\\,b
        + 2p\\,\\mathrm{cov}(a,b),

        \\mathrm{var}(\\mathrm{rpm}) = \\mathrm{var}\\,L + (1 - 1/n_B)^2\\,\\mathrm{var}\\,B_r
        + \\frac{1}{n_B^2}\\sum_{k \\ne r}\\mathrm{var}\\,B_k .

    At mass 0 the corrected value is :math:`B_{ref}` itself.

    A target is a stall (``rpm = 0``) where the readings at the point are a
    stall, where the whole line stalled, or where the corrected line is <= 0
    there (``rpm_raw``: where the uncorrected line is <= 0); its ``rpm_se`` is
    the scatter of one step mean about that line
    (``resid_sd``; the run's initial-state scatter where the line has none).
    Where the readings at the point are free rotation (the sand pushed aside,
    or dried), the contact line does not describe the point: ``valid`` is
    False there. Every target that is not ``valid`` is NaN.

    ``pooled_rpm`` is the mean over the runs with a valid target;
    ``pooled_rpm_se`` the larger of the propagated error of that mean (runs
    taken independent) and the between-run standard error ``sd/sqrt(n)``.
    """
    _need(trend)
    p = _points(points)
    status = trend["line_status"]
    okl = status == S.OK
    is0 = trend[schema.MASS] == 0
    lines = _corrected_lines(trend, p, okl, is0)
    raw, corr = lines["raw"], lines["corr"]

    reg = _regime_at(trend, p)
    meas_free = reg == S.FREE
    meas_stall = reg == S.STALLED
    stalled_anyway = (meas_stall | (status == S.STALLED_LINE)) & ~meas_free
    stall = stalled_anyway | (okl & (corr <= 0) & ~meas_free)
    stall_raw = stalled_anyway | (okl & (raw <= 0) & ~meas_free)
    valid = stall | (okl & ~meas_free & corr.notnull())

    se_stall = _stall_se(trend, is0)
    rpm = xr.where(stall, 0.0, corr).where(valid)
    rpm_se = xr.where(stall, se_stall, np.sqrt(lines["vcorr"])).where(valid)
    rpm_raw = xr.where(stall_raw, 0.0, raw).where(valid)
    rpm_raw_se = xr.where(stall_raw, se_stall, np.sqrt(lines["vraw"])).where(valid)
    n, pooled, pooled_se = _pooled(rpm, rpm_se, valid)

    dims4 = (schema.MOISTURE, schema.MASS, "point", schema.RUN)
    dimsb = (schema.MOISTURE, "point", schema.RUN)
    dims_pooled = (schema.MOISTURE, schema.MASS, "point")
    out = xr.Dataset(
        {
            "rpm": rpm.transpose(*dims4),
            "rpm_se": rpm_se.transpose(*dims4),
            "rpm_raw": rpm_raw.transpose(*dims4),
            "rpm_raw_se": rpm_raw_se.transpose(*dims4),
            "pooled_rpm": pooled.where(n > 0).transpose(*dims_pooled),
            "pooled_rpm_se": pooled_se.transpose(*dims_pooled),
            "pooled_rpm_raw": rpm_raw.mean(schema.RUN, skipna=True)
            .where(n > 0)
            .transpose(*dims_pooled),
            "baseline_rpm": lines["Br"].transpose(*dimsb),
            "baseline_rpm_se": np.sqrt(lines["vBr"]).transpose(*dimsb),
            "baseline_ref_rpm": lines["Bref"],
            "baseline_ref_rpm_se": np.sqrt(lines["vref"]),
            "valid": valid.transpose(*dims4),
            "stalled": (stall & valid).transpose(*dims4),
            "regime": reg.transpose(*dims4),
            "r2": trend["r2"],
            "line_status": status,
        }
    )
    out = out.drop_vars([c for c in out.coords if c not in (*schema.LINE_DIMS, "point")])
    schema.annotate(
        out,
        {
            **S.TARGETS,
            "r2": schema.TRENDLINES["r2"],
            "line_status": S.TRENDLINES_ALL["line_status"],
        },
    )
    out["regime"].attrs.update(trend["regime"].attrs)
    out["line_status"].attrs.update(trend["line_status"].attrs)
    return out


def _corrected_lines(trend: xr.Dataset, p, okl, is0) -> dict:
    """Each line's value at the points *p*, raw and baseline-corrected, with variances.

    Returns ``raw``, ``vraw``, ``corr``, ``vcorr`` (moisture, mass, point, run),
    the run's baseline ``Br``, ``vBr`` and the reference ``Bref``, ``vref``
    (see :func:`calibration_targets`, Notes).
    """
    va, vb, cv = trend["intercept_se"] ** 2, trend["slope_se"] ** 2, trend["slope_intercept_cov"]
    raw, vraw = _line(trend["intercept"], trend["slope"], va, vb, cv, p)
    bvalid, nB, Br, vBr, Bref, vref, vsum = _baselines(trend, p)
    c_self = xr.where(bvalid, 1.0 - 1.0 / max(nB, 1), 1.0)
    corr = raw - Br + Bref
    vcorr = vraw + c_self**2 * vBr + (vsum - vBr.where(bvalid, 0.0)) / max(nB, 1) ** 2
    corr = xr.where(is0 & okl, Bref, corr)
    vcorr = xr.where(is0 & okl, vref, vcorr)
    return {
        "raw": raw,
        "vraw": vraw,
        "corr": corr,
        "vcorr": vcorr,
        "Br": Br,
        "vBr": vBr,
        "Bref": Bref,
        "vref": vref,
    }


def _stall_se(trend: xr.Dataset, is0) -> xr.DataArray:
    """The standard error [1/min] of a stall target: the line's step scatter, else
    the run's initial-state scatter, else the median scatter of all lines."""
    sd_line = trend["resid_sd"]
    sd_base = (
        trend["resid_sd"].sel(
            {schema.MASS: trend[schema.MASS].values[np.argmax(is0.values)]}, drop=True
        )
        if bool(is0.any())
        else sd_line.median()
    )
    sd_all = float(sd_line.median(skipna=True)) if bool(sd_line.notnull().any()) else np.nan
    return sd_line.fillna(sd_base).fillna(sd_all)


def _pooled(rpm, rpm_se, valid):
    """``(n, pooled, pooled_se)`` over runs: the runs with a valid target, their
    mean, and the larger of its propagated and its between-run standard error."""
    n = valid.sum(schema.RUN)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        pooled = rpm.mean(schema.RUN, skipna=True)
        var_fit = (rpm_se**2).sum(schema.RUN, skipna=True) / n**2
        sd = rpm.std(schema.RUN, ddof=1, skipna=True)
    var_between = xr.where(n >= 2, sd**2 / n, 0.0)
    pooled_se = np.sqrt(np.maximum(var_fit, var_between.fillna(0.0))).where(n > 0)
    return n, pooled, pooled_se


def rpm_at(trend: xr.Dataset, pressure: float) -> xr.Dataset:
    """rpm per moisture and mass at one *pressure* [kPa], as the study's Table 4.

    Per run: the uncorrected trendline value (0 where it is <= 0 or the step is
    a stall), read from the contact line even where the sand dried and the
    shaft jumped back to free rotation at that pressure (as the study read its
    Table 4 from the trendlines); the run's initial-state line where the whole
    line is free rotation. ``regime`` says what was measured at the pressure.
    ``pooled_rpm`` is the mean over runs, ``pooled_rpm_sd``
    the between-run standard deviation.

    ``rpm_corrected`` and ``pooled_rpm_corrected`` are the same after the
    baseline correction (the reference initial state where the line is free).

    Returns
    -------
    xarray.Dataset
        ``rpm``, ``rpm_corrected``, ``regime`` (moisture, mass, run);
        ``pooled_rpm``, ``pooled_rpm_sd``, ``pooled_rpm_corrected``,
        ``pooled_rpm_corrected_sd``, ``n_runs`` (moisture, mass); attr
        ``pressure``.
    """
    _need(trend)
    p = float(_points([pressure])[0])
    status = trend["line_status"]
    okl = status == S.OK
    line = trend["intercept"] + trend["slope"] * p
    Br = (trend["baseline_intercept"] + trend["baseline_slope"] * p).where(
        trend["baseline_valid"].astype(bool)
    )
    reg = _regime_at(trend, _points([p])).isel(point=0, drop=True)
    free = (status == S.FREE_LINE) & (reg != S.STALLED)
    stall = ((reg == S.STALLED) | (status == S.STALLED_LINE) | (okl & (line <= 0))) & ~free
    val = xr.where(stall, 0.0, xr.where(free, Br, line.where(okl)))
    kind = xr.where(
        stall, S.STALLED, xr.where(free, S.FREE, xr.where(okl, S.CONTACT, S.NO_READING))
    )
    kind = xr.where(reg == S.FREE, S.FREE, kind)
    kind = xr.where(trend[schema.MASS] == 0, xr.where(stall, S.STALLED, S.INITIAL), kind)
    kind = kind.where(val.notnull(), S.NO_READING).astype(np.int8)
    # the same, corrected to the reference initial state (the day's engine taken out)
    valid_b = trend["baseline_valid"].astype(bool)
    nB = int(valid_b.sum())
    Bref = Br.sum() / nB if nB else np.nan
    corr = xr.where(trend[schema.MASS] == 0, Bref, line - Br + Bref)
    val_c = xr.where(stall | (okl & (corr <= 0)), 0.0, xr.where(free, Bref, corr.where(okl)))
    val_c = val_c.where(val.notnull())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        pooled = val.mean(schema.RUN, skipna=True)
        sd = val.std(schema.RUN, ddof=1, skipna=True)
        pooled_c = val_c.mean(schema.RUN, skipna=True)
        sd_c = val_c.std(schema.RUN, ddof=1, skipna=True)
    n = val.notnull().sum(schema.RUN)
    out = xr.Dataset(
        {
            "rpm": val.transpose(*schema.LINE_DIMS),
            "regime": kind.transpose(*schema.LINE_DIMS),
            "pooled_rpm": pooled,
            "pooled_rpm_sd": sd.where(n >= 2),
            "rpm_corrected": val_c.transpose(*schema.LINE_DIMS),
            "pooled_rpm_corrected": pooled_c,
            "pooled_rpm_corrected_sd": sd_c.where(n >= 2),
            "n_runs": n.astype(np.int32),
        }
    )
    out = out.drop_vars([c for c in out.coords if c not in schema.LINE_DIMS])
    units = schema.RPM_UNITS
    out["rpm"].attrs = {"units": units, "long_name": f"rpm of the run at {p:g} kPa"}
    out["regime"].attrs = dict(trend["regime"].attrs, long_name=f"regime at {p:g} kPa")
    out["pooled_rpm"].attrs = {"units": units, "long_name": f"rpm at {p:g} kPa, mean over runs"}
    out["pooled_rpm_sd"].attrs = {"units": units, "long_name": "between-run standard deviation"}
    out["n_runs"].attrs = {"units": "1", "long_name": "runs with a value"}
    out["rpm_corrected"].attrs = {
        "units": units,
        "long_name": f"rpm of the run at {p:g} kPa, corrected to the reference initial state",
    }
    out["pooled_rpm_corrected"].attrs = {
        "units": units,
        "long_name": f"corrected rpm at {p:g} kPa, mean over runs",
    }
    out["pooled_rpm_corrected_sd"].attrs = {
        "units": units,
        "long_name": "between-run standard deviation of the corrected rpm",
    }
    schema.annotate(out)
    out.attrs["pressure"] = p
    out.attrs["pressure_units"] = "kPa"
    return out
