"""Vectorised straight-line estimators over many lines at once.

Every function here works on plain numpy arrays whose last axes are
``(pressure, repeat)`` (readings) or ``(pressure,)`` (steps); all leading axes
are lines. Nothing loops over lines in Python, which is what makes a fit of
10^5 lines take a fraction of a second.

Two estimators:

* :func:`ols_lines`, ordinary least squares on every reading (all repeats),
  with two covariance estimates (see Notes there);
* :func:`york_lines`, the errors-in-variables straight line of York et al.
  (2004), with a reading error on the pressure and the repeat scatter on rpm.
"""

from __future__ import annotations

import numpy as np

__all__ = ["StepStats", "step_stats", "ols_lines", "york_lines", "line_value_var"]


class StepStats:
    """Per-step sums of the readings that a fit uses.

    Attributes (arrays of shape ``lines + (pressure,)``)
    ----------------------------------------------------
    n : number of used readings at the step
    mean : mean of the used readings [1/min], NaN where ``n == 0``
    ssw : sum of squared deviations from the step mean [(1/min)^2]
    """

    def __init__(self, n, mean, ssw):
        self.n = n
        self.mean = mean
        self.ssw = ssw


def step_stats(y, use):
    """Reduce readings ``y[..., pressure, repeat]`` to per-step sums over ``use``.

    Parameters
    ----------
    y : ndarray
        Readings [1/min]; NaN where nothing was read.
    use : ndarray of bool
        Same shape: which readings enter the fit.
    """
    use = use & np.isfinite(y)
    yz = np.where(use, y, 0.0)
    n = np.count_nonzero(use, axis=-1).astype(float)
    s1 = yz.sum(axis=-1)
    s2 = np.einsum("...i,...i->...", yz, yz)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / n
        # sum of squares about the mean; rpm values are O(10^3) and repeats agree to
        # O(1), so the one-pass form keeps ~10 significant digits in float64
        ssw = np.where(n > 0, np.maximum(s2 - s1 * mean, 0.0), 0.0)
    return StepStats(n, mean, ssw)


def ols_lines(x, st: StepStats, *, min_steps: int = 3, pressure_sd=None):
    """Ordinary least squares ``y = a + b x`` on every used reading, per line.

    Parameters
    ----------
    x : ndarray, shape ``(pressure,)`` or broadcastable to ``st.n``
        Gauge pressure of each step [kPa].
    st : StepStats
        Per-step sums of the used readings.
    min_steps : int
        Lines with fewer distinct pressure steps get NaN estimates.
    pressure_sd : ndarray or float, optional
        Standard uncertainty of a pressure reading [kPa], broadcastable to the
        line axes. When given, the step-level residual variance is never taken
        below what this reading error and the repeat scatter alone would give
        (see Notes).

    Returns
    -------
    dict of ndarray (shape = the leading line axes)
        ``intercept`` [1/min], ``slope`` [1/min/kPa], ``var_intercept``,
        ``var_slope``, ``cov`` (step-level covariance, see Notes),
        ``var_intercept_iid``, ``var_slope_iid``, ``cov_iid`` (readings taken as
        independent), ``r2``, ``n_readings``, ``n_steps``, ``dof`` (steps - 2),
        ``resid_sd`` [1/min] (scatter of a step mean about the line),
        ``within_sd`` [1/min] (pooled scatter of the repeats within a step).

    Notes
    -----
    With :math:`n_i` readings of mean :math:`\\bar y_i` at pressure :math:`x_i`,
    OLS over all readings is weighted least squares on the step means with
    weights :math:`n_i`:

    .. math::

        b = \\frac{\\sum n_i (x_i-\\bar x)(\\bar y_i-\\bar y)}{S_{xx}},\\quad
        a = \\bar y - b \\bar x,\\quad S_{xx} = \\sum n_i (x_i-\\bar x)^2 .

    :math:`R^2 = 1 - SS_{res}/SS_{tot}` over all readings, the within-step
    scatter included.

    The repeats of one step share the one regulator setting, so the pressure
    reading error moves all of them together; treating them as independent
    (``*_iid``, statsmodels' default OLS covariance) understates the error.
    The step-level covariance takes the residual variance from the step means,

    .. math::

        s^2 = \\frac{\\sum n_i (\\bar y_i - a - b x_i)^2}{K - 2},\\quad
        \\mathrm{var}\\,b = s^2/S_{xx},\\quad
        \\mathrm{var}\\,a = s^2 (1/N + \\bar x^2/S_{xx}),\\quad
        \\mathrm{cov}(a,b) = -s^2 \\bar x/S_{xx},

    which is statsmodels' WLS on the step means with weights :math:`n_i`
    (exactly so), with :math:`K` steps and :math:`N` readings.

    With few steps (3 or 4) :math:`s^2` is itself very uncertain and can come
    out far too small. With ``pressure_sd`` the scale used (``scale``) is
    :math:`\\max(s^2, \\overline{n_i (b^2 \\sigma_x^2 + s_w^2/n_i)})`: a step mean
    scatters at least by the slope times the pressure reading error plus the
    repeat scatter :math:`s_w`. ``scale_resid`` is :math:`s^2` itself.
    """
    n = st.n
    x = np.broadcast_to(np.asarray(x, float), n.shape)
    has = n > 0
    yb = np.where(has, st.mean, 0.0)
    N = n.sum(axis=-1)
    K = has.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        xm = (n * x).sum(axis=-1) / N
        ym = (n * yb).sum(axis=-1) / N
        dx = np.where(has, x - xm[..., None], 0.0)
        dy = np.where(has, yb - ym[..., None], 0.0)
        sxx = (n * dx * dx).sum(axis=-1)
        sxy = (n * dx * dy).sum(axis=-1)
        b = sxy / sxx
        a = ym - b * xm
        r = np.where(has, yb - a[..., None] - b[..., None] * x, 0.0)
        ssb = (n * r * r).sum(axis=-1)
        ssw = st.ssw.sum(axis=-1)
        sst = (n * dy * dy).sum(axis=-1) + ssw
        r2 = 1.0 - (ssb + ssw) / sst
        dof = K - 2
        s2 = ssb / dof
        s2_iid = (ssb + ssw) / (N - 2)
        inv_a = 1.0 / N + xm * xm / sxx
        inv_b = 1.0 / sxx
        inv_c = -xm / sxx
        resid_sd = np.sqrt(s2 * K / N)
        within_sd = np.sqrt(ssw / (N - K))
        s2_resid = s2
        if pressure_sd is not None:
            sw2 = np.where(np.isfinite(within_sd), within_sd**2, 0.0)
            vx = np.broadcast_to(np.asarray(pressure_sd, float) ** 2, K.shape)
            floor = (
                np.where(has, n * (b * b * vx)[..., None] + sw2[..., None], 0.0).sum(axis=-1) / K
            )
            s2 = np.fmax(s2, floor)
    bad = (K < max(min_steps, 3)) | ~(sxx > 0)
    with np.errstate(invalid="ignore"):
        out = _ols_out(a, b, s2, s2_iid, inv_a, inv_b, inv_c, r2, resid_sd, within_sd)
        out["scale"] = s2
        out["scale_resid"] = s2_resid
    for k in out:
        out[k] = np.where(bad, np.nan, out[k])
    out["n_readings"] = N.astype(int)
    out["n_steps"] = K.astype(int)
    out["dof"] = np.where(bad, 0, dof).astype(int)
    return out


def _ols_out(a, b, s2, s2_iid, inv_a, inv_b, inv_c, r2, resid_sd, within_sd):
    return {
        "intercept": a,
        "slope": b,
        "var_intercept": s2 * inv_a,
        "var_slope": s2 * inv_b,
        "cov": s2 * inv_c,
        "var_intercept_iid": s2_iid * inv_a,
        "var_slope_iid": s2_iid * inv_b,
        "cov_iid": s2_iid * inv_c,
        "r2": r2,
        "resid_sd": resid_sd,
        "within_sd": within_sd,
    }


def york_lines(
    x, st: StepStats, pressure_sd, *, sigma_y_floor=1e-3, min_steps=3, max_iter=100, rtol=1e-10
):
    """Errors-in-variables straight line (York et al. 2004), vectorised over lines.

    Each step mean :math:`(x_i, \\bar y_i)` carries an error :math:`\\sigma_x`
    on the pressure (the gauge reading error of the step) and
    :math:`\\sigma_{y,i} = s_w/\\sqrt{n_i}` on rpm, where :math:`s_w` is the
    line's pooled scatter of repeats within a step.

    Parameters
    ----------
    x : ndarray
        Gauge pressure per step [kPa], broadcastable to ``st.n``.
    st : StepStats
        Per-step sums of the used readings.
    pressure_sd : ndarray or float
        Standard uncertainty of a pressure reading [kPa], broadcastable to the
        line axes.
    sigma_y_floor : float
        Lower bound on :math:`\\sigma_{y,i}` [1/min] (identical repeats).
    min_steps : int
        Lines with fewer steps get NaN.

    Returns
    -------
    dict of ndarray
        ``intercept``, ``slope``, ``var_intercept``, ``var_slope``, ``cov``,
        ``chi2_reduced`` (MSWD), ``converged`` (bool), ``n_iter``; and
        ``var_intercept_model``, ``var_slope_model``, ``cov_model``, the
        covariance from the stated errors alone (not scaled).

    Notes
    -----
    The iteration (York et al. 2004, section 3, uncorrelated errors) is

    .. math::

        W_i = \\frac{1}{\\sigma_{y,i}^2 + b^2 \\sigma_{x}^2},\\quad
        \\beta_i = W_i\\,(U_i \\sigma_{y,i}^2 + b V_i \\sigma_x^2),\\quad
        b = \\frac{\\sum W_i \\beta_i V_i}{\\sum W_i \\beta_i U_i},

    with :math:`U, V` the deviations from the :math:`W`-weighted means. The
    standard errors are York's, multiplied, as scipy.odr does, by the reduced
    chi-square :math:`\\sum W_i (\\bar y_i - a - b x_i)^2/(K-2)`, so an
    under-stated reading error does not give over-confident lines.

    References
    ----------
    York, D., Evensen, N. M., Martinez, M. L., De Basabe Delgado, J. (2004).
    Unified equations for the slope, intercept, and standard errors of the best
    straight line. American Journal of Physics 72, 367-375.
    """
    n = st.n
    x = np.broadcast_to(np.asarray(x, float), n.shape)
    has = n > 0
    K = has.sum(axis=-1)
    N = n.sum(axis=-1)
    y = np.where(has, st.mean, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        sw2 = st.ssw.sum(axis=-1) / (N - K)
    sw2 = np.where(np.isfinite(sw2), sw2, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        vy = np.maximum(sw2[..., None] / n, sigma_y_floor**2)
    vy = np.where(has, vy, 1.0)
    vx = np.broadcast_to(np.asarray(pressure_sd, float) ** 2, K.shape)[..., None]
    # start from OLS on the means
    ols = ols_lines(x, StepStats(has.astype(float), st.mean, np.zeros_like(n)), min_steps=2)
    b = np.where(np.isfinite(ols["slope"]), ols["slope"], 0.0)
    conv = np.zeros(K.shape, bool)
    it = 0

    def terms(b):
        # York (2004) weights, weighted means, centred data and beta at slope b
        W = np.where(has, 1.0 / (vy + b[..., None] ** 2 * vx), 0.0)
        Ws = W.sum(axis=-1)
        xb = (W * x).sum(axis=-1) / Ws
        yb = (W * y).sum(axis=-1) / Ws
        U = x - xb[..., None]
        V = y - yb[..., None]
        beta = W * (U * vy + b[..., None] * V * vx)
        return W, Ws, xb, yb, U, V, beta

    with np.errstate(invalid="ignore", divide="ignore"):
        for it in range(1, max_iter + 1):  # noqa: B007
            W, _, _, _, U, V, beta = terms(b)
            b_new = (W * beta * V).sum(axis=-1) / (W * beta * U).sum(axis=-1)
            conv = np.abs(b_new - b) <= rtol * np.maximum(np.abs(b_new), 1e-12)
            b = np.where(np.isfinite(b_new), b_new, b)
            if conv[K >= min_steps].all():
                break
        W, Ws, xb, yb, U, V, beta = terms(b)
        a = yb - b * xb
        xadj = xb[..., None] + beta
        xadj_m = (W * xadj).sum(axis=-1) / Ws
        u = np.where(has, xadj - xadj_m[..., None], 0.0)
        var_b = 1.0 / (W * u * u).sum(axis=-1)
        var_a = 1.0 / Ws + xadj_m**2 * var_b
        cov = -xadj_m * var_b
        res = np.where(has, y - a[..., None] - b[..., None] * x, 0.0)
        chi2r = (W * res * res).sum(axis=-1) / (K - 2)
        out = {
            "intercept": a,
            "slope": b,
            "var_intercept": var_a * np.fmax(chi2r, 1.0),
            "var_slope": var_b * np.fmax(chi2r, 1.0),
            "cov": cov * np.fmax(chi2r, 1.0),
            "var_intercept_model": var_a,
            "var_slope_model": var_b,
            "cov_model": cov,
            "chi2_reduced": chi2r,
        }
    bad = K < max(min_steps, 3)
    for k in out:
        out[k] = np.where(bad, np.nan, out[k])
    out["converged"] = conv & ~bad
    out["n_iter"] = it
    return out


def line_value_var(p, var_a, var_b, cov):
    """Variance of ``a + b p`` [(1/min)^2]: ``var a + p^2 var b + 2 p cov(a, b)``."""
    return var_a + p * p * var_b + 2.0 * p * cov
