"""Per-line statsmodels summaries and the text summary of a fit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from .. import schema
from ..errors import InputError
from . import spec as S


@dataclass
class LineSummary:
    """Full statsmodels summary of one trendline.

    Attributes
    ----------
    ols : statsmodels RegressionResults
        OLS on every used reading (readings taken independent; matches
        ``slope_se_iid``).
    steps : statsmodels RegressionResults
        WLS on the step means, weights = readings per step, with the stored
        ``step_scale`` as its fixed scale (matches ``slope_se``).
    pressure, rpm : ndarray
        The used readings [kPa], [1/min].
    """

    key: dict
    ols: object
    steps: object
    pressure: np.ndarray
    rpm: np.ndarray

    def summary(self) -> str:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # statsmodels' small-sample normality tests
            return self._summary()

    def _summary(self) -> str:
        head = ", ".join(f"{k} = {v:g}" for k, v in self.key.items())
        return (
            f"Trendline {head}: rpm = intercept + slope * pressure\n"
            "OLS on every reading (readings taken independent):\n"
            f"{self.ols.summary(xname=['intercept', 'slope'], yname='rpm')}\n\n"
            "WLS on the step means (the covariance sandcal stores):\n"
            f"{self.steps.summary(xname=['intercept', 'slope'], yname='rpm')}"
        )


def line_summary(trend: xr.Dataset, moisture: float, mass: float, run: int) -> LineSummary:
    """Refit one line with statsmodels from the readings stored in *trend*.

    Parameters
    ----------
    trend : xarray.Dataset
        ``trendlines.nc`` (needs ``rpm`` and ``regime``).
    moisture : [percent]
    mass : [kg]
    run : int
    """
    import statsmodels.api as sm

    key = {schema.MOISTURE: moisture, schema.MASS: mass, schema.RUN: run}
    try:
        sel = trend[["rpm", "regime"]].sel(key)
    except KeyError as exc:
        raise InputError("no such line in the trendlines", value=key) from exc
    y = sel["rpm"].transpose(schema.PRESSURE, schema.REPEAT).values
    reg = sel["regime"].transpose(schema.PRESSURE).values
    x = sel[schema.PRESSURE].values.astype(float)
    use = np.isin(reg, (S.CONTACT, S.INITIAL))[:, None] & np.isfinite(y) & (y != 0)
    steps = use.any(axis=1)
    if steps.sum() < 3:
        raise InputError("the line has fewer than 3 fitted steps; no summary", value=key)
    xx = np.broadcast_to(x[:, None], y.shape)[use]
    yy = y[use]
    ols = sm.OLS(yy, sm.add_constant(xx)).fit()
    n = use.sum(axis=1)[steps]
    ym = np.array([y[i][use[i]].mean() for i in np.flatnonzero(steps)])
    wls = sm.WLS(ym, sm.add_constant(x[steps]), weights=n)
    scale = float(trend["step_scale"].sel(key)) if "step_scale" in trend else np.nan
    wls = (
        wls.fit(cov_type="fixed scale", cov_kwds={"scale": scale})
        if np.isfinite(scale)
        else wls.fit()
    )
    return LineSummary(key, ols, wls, xx, yy)


def _lines_where(trend: xr.Dataset, mask: xr.DataArray):
    """The (moisture, mass, run) of each line where *mask* is true."""
    where = np.nonzero(mask.values)
    coords = [trend[d].values[i] for d, i in zip(schema.LINE_DIMS, where, strict=True)]
    return zip(*coords, strict=True)


def summary(trend: xr.Dataset) -> str:
    """A short text summary of *trend*: line counts, flags, the failing lines."""
    st = trend["line_status"]
    lines = [f"{int(st.size)} lines (moisture x mass x run):"]
    for code, name in S.STATUS_MEANINGS.items():
        k = int((st == code).sum())
        if k:
            lines.append(f"  {name:15s} {k}")
    r2_min = float(trend.attrs.get("r2_min", np.nan))
    low = trend["r2_low"].astype(bool)
    lines.append(f"R2 below {r2_min:g}: {int(low.sum())} line(s)")
    for m, a, r in _lines_where(trend, low):
        r2 = float(trend["r2"].sel(moisture=m, mass=a, run=r))
        lines.append(f"  moisture {m:g} %, mass {a:g} kg, run {r}: R2 = {r2:.3f}")
    few = st == S.TOO_FEW
    if bool(few.any()):
        lines.append("too few contact points (not fitted):")
        for m, a, r in _lines_where(trend, few):
            k = int(trend["n_steps"].sel(moisture=m, mass=a, run=r))
            lines.append(f"  moisture {m:g} %, mass {a:g} kg, run {r}: {k} step(s)")
    reg = trend["regime"]
    counts = ", ".join(f"{name} {int((reg == c).sum())}" for c, name in S.REGIME_MEANINGS.items())
    lines.append(f"steps by regime: {counts}")
    if "baseline_range_rpm" in trend and trend["baseline_range_rpm"].notnull().any():
        rng = trend["baseline_range_rpm"]
        pmax = float(rng[schema.PRESSURE].max())
        lines.append(
            f"initial states: {int(trend['baseline_valid'].sum())} lines, spread "
            f"{float(rng.sel({schema.PRESSURE: pmax})):.0f} rpm (max - min) at {pmax:g} kPa"
        )
    return "\n".join(lines)
