"""Trendlines: estimators against their formulas, regimes, baselines, targets."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as hs

from _fit_data import make_experiments
from sandcal import schema
from sandcal.errors import InputError
from sandcal.fit import (
    calibration_targets,
    fit_trendlines,
    line_summary,
    rpm_at,
    summary,
)
from sandcal.fit import spec as S
from sandcal.fit.lines import ols_lines, step_stats, york_lines


@pytest.fixture(scope="module")
def campaign():
    ds, truth = make_experiments(seed=1)
    return ds, truth, fit_trendlines(ds)


# --- the estimators ----------------------------------------------------------


def test_ols_matches_statsmodels_both_covariances(campaign):
    _, _, t = campaign
    for m, a, r in [(0.0, 10.0, 1), (2.0, 12.5, 2), (2.0, 0.0, 1)]:
        rep = line_summary(t, m, a, r)
        line = t.sel(moisture=m, mass=a, run=r)
        np.testing.assert_allclose(rep.ols.params, [line.intercept, line.slope], rtol=1e-9)
        np.testing.assert_allclose(
            rep.ols.bse, [line.intercept_se_iid, line.slope_se_iid], rtol=1e-9
        )
        np.testing.assert_allclose(rep.ols.rsquared, line.r2, rtol=1e-9)
        np.testing.assert_allclose(rep.steps.params, rep.ols.params, rtol=1e-9)
        np.testing.assert_allclose(rep.steps.bse, [line.intercept_se, line.slope_se], rtol=1e-9)
        np.testing.assert_allclose(
            rep.steps.cov_params()[0, 1], line.slope_intercept_cov, rtol=1e-9
        )
        from scipy import stats

        tq = stats.t.ppf(0.975, int(line.n_steps) - 2)
        np.testing.assert_allclose(
            [line.slope - tq * line.slope_se, line.slope + tq * line.slope_se],
            [line.slope_ci_low, line.slope_ci_high],
            rtol=1e-9,
        )
        assert "Trendline" in rep.summary()


def test_ols_exact_on_a_noiseless_line():
    x = np.arange(0, 701, 50.0)
    y = (-120.0 + 0.85 * x)[None, :, None] * np.ones((1, 1, 5))
    out = ols_lines(x, step_stats(y, np.ones_like(y, bool)))
    np.testing.assert_allclose(out["slope"], 0.85, rtol=1e-12)
    np.testing.assert_allclose(out["intercept"], -120.0, rtol=1e-12)
    np.testing.assert_allclose(out["r2"], 1.0)


@settings(max_examples=60, deadline=None)
@given(
    a=hs.floats(-500, 500),
    b=hs.floats(-3, 3).filter(lambda v: abs(v) > 1e-3),
    xs=hs.lists(hs.integers(0, 40), min_size=3, max_size=15, unique=True),
    reps=hs.integers(1, 6),
)
def test_noiseless_lines_are_recovered_by_both_estimators(a, b, xs, reps):
    x = np.array(sorted(xs), float) * 25.0
    y = np.repeat((a + b * x)[None, :, None], reps, axis=2)
    st = step_stats(y, np.ones_like(y, bool))
    for out in (ols_lines(x, st), york_lines(x, st, 10.0)):
        np.testing.assert_allclose(out["slope"], b, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(out["intercept"], a, rtol=1e-7, atol=1e-6)


def test_ols_hand_computed_r2_and_se():
    x = np.array([100.0, 200.0, 300.0, 400.0])
    y = np.array([[10.0, 12.0], [30.0, 30.0], [49.0, 51.0], [71.0, 69.0]])[None]
    out = ols_lines(x, step_stats(y, np.ones_like(y, bool)))
    X = np.repeat(x, 2)
    Y = y[0].ravel()
    b, a = np.polyfit(X, Y, 1)
    res = Y - a - b * X
    r2 = 1 - (res**2).sum() / ((Y - Y.mean()) ** 2).sum()
    s2 = (res**2).sum() / (len(Y) - 2)
    np.testing.assert_allclose(out["slope"], b)
    np.testing.assert_allclose(out["r2"], r2)
    np.testing.assert_allclose(out["var_slope_iid"], s2 / ((X - X.mean()) ** 2).sum())
    # step-level: residual variance of the means, K - 2 = 2 dof, weights 2
    ym = y[0].mean(1)
    rm = ym - a - b * x
    np.testing.assert_allclose(
        out["var_slope"], 2 * (rm**2).sum() / 2 / (2 * ((x - x.mean()) ** 2).sum())
    )


def test_york_agrees_with_scipy_odr():
    odr = pytest.importorskip("scipy.odr")
    rng = np.random.default_rng(3)
    x = np.arange(150, 701, 50.0)
    off = rng.uniform(-25, 25, x.size)
    y = (-100 + 0.8 * (x + off))[None, :, None] + rng.normal(0, 3, (1, x.size, 5))
    st = step_stats(y, np.ones_like(y, bool))
    sx = 25 / np.sqrt(3)
    out = york_lines(x, st, sx)
    sy = np.sqrt(st.ssw.sum() / (st.n.sum() - x.size) / st.n[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        data = odr.RealData(x, st.mean[0], sx=np.full(x.size, sx), sy=sy)
        res = odr.ODR(data, odr.unilinear, beta0=[0.8, -100]).run()
    np.testing.assert_allclose(out["slope"][0], res.beta[0], rtol=1e-6)
    np.testing.assert_allclose(out["intercept"][0], res.beta[1], rtol=1e-5)
    # scipy.odr scales by the reduced chi-square always; sandcal only where it exceeds 1
    np.testing.assert_allclose(out["chi2_reduced"][0], res.res_var, rtol=1e-3)
    sd = res.sd_beta[0] * np.sqrt(max(res.res_var, 1.0) / res.res_var)
    np.testing.assert_allclose(np.sqrt(out["var_slope"][0]), sd, rtol=2e-2)
    assert out["converged"][0]


def test_york_reduces_to_ols_without_pressure_error():
    rng = np.random.default_rng(4)
    x = np.arange(100, 701, 50.0)
    y = (-50 + 0.7 * x)[None, None, :, None] + rng.normal(0, 4, (2, 3, x.size, 5))
    st = step_stats(y, np.ones_like(y, bool))
    o = ols_lines(x, st)
    yk = york_lines(x, st, 0.0)
    np.testing.assert_allclose(yk["slope"], o["slope"], rtol=1e-9)
    np.testing.assert_allclose(yk["intercept"], o["intercept"], rtol=1e-7)


def _coverage(t, truth, prefix=""):
    ok = t["line_status"] == S.OK
    inside = []
    for p in ("slope", "intercept"):
        est = t[prefix + p].where(ok)
        se = t[prefix + p + "_se"].where(ok)
        z = np.abs(est - truth[p]) / se
        inside.append((z <= 3).values[ok.values])
    return np.concatenate(inside)


def test_fitted_lines_lie_within_3_se_of_the_truth():
    """>= 95 % of slopes and intercepts within 3 SE of the known line, OLS and York."""
    hits, hits_odr = [], []
    for seed in range(6):
        ds, truth = make_experiments(
            moistures=(0.0, 1.0, 2.0, 3.0),
            runs=(1, 2, 3),
            masses=(0.0, 2.5, 5.0, 7.5, 10.0),
            seed=100 + seed,
        )
        t = fit_trendlines(ds)
        hits.append(_coverage(t, truth))
        hits_odr.append(_coverage(t, truth, "odr_"))
    hits, hits_odr = np.concatenate(hits), np.concatenate(hits_odr)
    assert hits.size > 300
    assert hits.mean() >= 0.95, hits.mean()
    assert hits_odr.mean() >= 0.95, hits_odr.mean()


def test_step_scale_never_below_the_reading_error_model():
    """A few-step line that happens to fit perfectly still gets the gauge error."""
    x = np.array([500.0, 600.0, 700.0])
    y = (-300 + 0.7 * x)[None, :, None] + np.array([[[-0.1, 0.0, 0.1]]])
    st = step_stats(y, np.ones_like(y, bool))
    bare = ols_lines(x, st)
    floor = ols_lines(x, st, pressure_sd=10.0)
    sw2 = 0.01  # pooled repeat variance
    want = 3 * (0.7**2 * 10.0**2) + sw2  # n (b^2 sx^2) + sw^2
    np.testing.assert_allclose(floor["scale"], want, rtol=1e-6)
    np.testing.assert_allclose(floor["var_slope"], want / (3 * 2 * 100.0**2), rtol=1e-6)
    assert bare["var_slope"][0] < 1e-6 * floor["var_slope"][0]
    np.testing.assert_allclose(floor["slope"], bare["slope"])


def test_session_pressure_scatter_is_recovered():
    """Uniform +-25 kPa step offsets have sd 25/sqrt(3) = 14.4 kPa."""
    ds, _ = make_experiments(
        moistures=(0.0, 1.0, 2.0), masses=(0.0, 5.0, 7.5, 10.0), runs=(1, 2, 3), seed=12
    )
    t = fit_trendlines(ds)
    np.testing.assert_allclose(float(t["pressure_sd_fit"].median()), 25 / np.sqrt(3), rtol=0.25)
    np.testing.assert_allclose(t["pressure_sd"], 25 / np.sqrt(3))


def test_readings_taken_independent_understate_the_error():
    """The repeats share one pressure offset: the iid SE is smaller than the step-level SE."""
    ds, _ = make_experiments(seed=5, rpm_sd=1.0)
    t = fit_trendlines(ds)
    ok = t["line_status"] == S.OK
    ratio = (t["slope_se_iid"] / t["slope_se"]).where(ok)
    assert float(ratio.median()) < 0.7


# --- regimes -----------------------------------------------------------------


def test_regimes_free_stalled_contact(campaign):
    ds, truth, t = campaign
    reg = t["regime"]
    # free masses (<= 2.5 kg) are free rotation wherever they turn, their lines not invented
    free = t.sel(mass=2.5)
    assert set(np.unique(free["regime"].values)) <= {S.STALLED, S.FREE}
    assert (free["line_status"] == S.FREE_LINE).all()
    assert free["slope"].isnull().all()
    # mass 0 turning steps are initial state, never free or contact
    assert set(np.unique(reg.sel(mass=0.0).values)) <= {S.STALLED, S.INITIAL}
    # steps that read 0 are stalled
    allzero = (ds["rpm"] == 0).all("repeat")
    assert (reg.where(allzero) == S.STALLED).sum() == allzero.sum()
    # heavy masses in contact where they turn
    heavy = t.sel(mass=12.5)
    turning = ~(ds["rpm"].sel(mass=12.5) == 0).all("repeat")
    assert (heavy["regime"].where(turning) == S.CONTACT).sum() == turning.sum()
    assert reg.attrs["flag_meanings"].split() == list(S.REGIME_MEANINGS.values())


def test_drying_jump_back_to_the_initial_state_is_free_rotation():
    ds, truth = make_experiments(moistures=(0.0,), seed=7)
    # above 550 kPa the 10 kg sand dries and the shaft jumps back to the initial state
    base = ds["rpm"].sel(mass=0.0)
    jump = ds[schema.PRESSURE] > 550
    ds["rpm"].loc[{"mass": 10.0}] = xr.where(jump, base, ds["rpm"].sel(mass=10.0))
    t = fit_trendlines(ds)
    line = t.sel(moisture=0.0, mass=10.0)
    assert (line["regime"].sel(pressure=slice(600, None)) == S.FREE).all()
    contact = line["regime"].sel(pressure=slice(None, 550))
    assert ((contact == S.CONTACT).sum("pressure") >= 5).all()
    assert (line["line_status"] == S.OK).all()
    z = np.abs(line["slope"] - truth["slope"].sel(moisture=0.0, mass=10.0)) / line["slope_se"]
    assert (z < 4).all()


def test_no_gradient_lines_are_flagged_not_invented():
    """8 %: every step either free rotation or stalled; no line is fitted."""
    ds, _ = make_experiments(moistures=(8.0,), seed=8)
    heavy = ds[schema.MASS] >= 7.5
    base = ds["rpm"].sel(mass=0.0)
    ds["rpm"] = xr.where(heavy & (ds["mass"] > 10), 0.0, xr.where(heavy, base, ds["rpm"]))
    t = fit_trendlines(ds)
    st = t["line_status"].sel(mass=slice(0.1, None))
    assert set(np.unique(st.values)) <= {S.FREE_LINE, S.STALLED_LINE}
    assert t["slope"].sel(mass=slice(0.1, None)).isnull().all()
    assert (t["line_status"].sel(mass=12.5) == S.STALLED_LINE).all()


def test_too_few_contact_points_flagged():
    ds, _ = make_experiments(moistures=(2.0,), seed=9)
    keep = ds[schema.PRESSURE].isin([0, 600, 650])
    ds["rpm"].loc[{"mass": 12.5}] = ds["rpm"].sel(mass=12.5).where(keep)
    t = fit_trendlines(ds)
    line = t.sel(moisture=2.0, mass=12.5)
    assert (line["line_status"] == S.TOO_FEW).all()
    assert line["slope"].isnull().all() and line["r2"].isnull().all()
    assert "too few contact points" in summary(t)


def test_low_r2_flagged_and_named(campaign):
    ds, _ = make_experiments(moistures=(0.0,), seed=10)
    noisy = ds["rpm"].sel(mass=10.0, run=2)
    rng = np.random.default_rng(0)
    ds["rpm"].loc[{"mass": 10.0, "run": 2}] = xr.where(
        noisy > 0, noisy + rng.normal(0, 60, noisy.shape), noisy
    )
    t = fit_trendlines(ds, r2_min=0.915)
    r2 = float(t["r2"].sel(moisture=0.0, mass=10.0, run=2))
    assert r2 < 0.915
    assert bool(t["r2_low"].sel(moisture=0.0, mass=10.0, run=2))
    assert int(t["r2_low"].sum()) == int((t["r2"] < 0.915).sum())
    assert "mass 10 kg, run 2" in summary(t)
    assert t.attrs["r2_min"] == 0.915
    t2 = fit_trendlines(ds, r2_min=0.0)
    assert int(t2["r2_low"].sum()) == 0


def test_bad_datasets_get_input_errors():
    ds, _ = make_experiments()
    with pytest.raises(InputError, match="rpm"):
        fit_trendlines(ds.drop_vars("rpm"))
    with pytest.raises(InputError, match="mass 0"):
        fit_trendlines(ds.sel(mass=slice(1, None)))


# --- baselines, pooled lines ---------------------------------------------------


def test_baseline_correction_formula(campaign):
    ds, truth, t = campaign
    B = t["baseline_intercept"] + t["baseline_slope"] * t[schema.PRESSURE]
    Bref = t["baseline_ref_intercept"] + t["baseline_ref_slope"] * t[schema.PRESSURE]
    want = xr.where(t["rpm"] == 0, 0.0, t["rpm"] - B + Bref)
    xr.testing.assert_allclose(t["rpm_corrected"], want.transpose(*t["rpm"].dims))
    xr.testing.assert_allclose(t["rpm_drop"], (B - t["rpm"]).transpose(*t["rpm"].dims))
    # the reference is the mean of the mass-0 lines over all runs and moistures
    np.testing.assert_allclose(t["baseline_ref_slope"], t["slope"].sel(mass=0).mean())
    np.testing.assert_allclose(t["baseline_ref_intercept"], t["intercept"].sel(mass=0).mean())
    np.testing.assert_allclose(t["baseline_slope"], t["slope"].sel(mass=0))
    xr.testing.assert_allclose(
        t["slope_corrected"].sel(mass=10.0),
        t["slope"].sel(mass=10.0) - t["baseline_slope"] + t["baseline_ref_slope"],
    )
    xr.testing.assert_allclose(
        t["drop_intercept"],
        (t["baseline_intercept"] - t["intercept"]).transpose(*t["intercept"].dims),
    )
    # the day-to-day difference is removed: runs differ by ~50 rpm raw, not after correction
    ds, _ = make_experiments(base_intercept=(-60.0, -10.0), base_slope=(0.8, 0.8), seed=11)
    t = fit_trendlines(ds)
    raw = t["fitted_rpm"].sel(mass=10.0, pressure=500)
    cor = t["fitted_rpm_corrected"].sel(mass=10.0, pressure=500)
    assert float(np.abs(raw.diff("run")).min()) > 35
    assert float(np.abs(cor.diff("run")).max()) < 15
    # spread of the initial states
    b700 = t["baseline_rpm"].sel(pressure=700)
    np.testing.assert_allclose(t["baseline_range_rpm"].sel(pressure=700), b700.max() - b700.min())


def test_pooled_lines_are_the_mean_of_the_runs(campaign):
    _, _, t = campaign
    xr.testing.assert_allclose(t["pooled_slope"], t["slope"].mean("run"))
    xr.testing.assert_allclose(t["pooled_intercept_sd"], t["intercept"].std("run", ddof=1))
    xr.testing.assert_allclose(t["pooled_rpm"], t["fitted_rpm"].mean("run"))
    assert (t["pooled_n_runs"].sel(mass=10.0) == 2).all()


def test_all_outputs_have_units(campaign):
    _, _, t = campaign
    for name in list(t.data_vars) + list(t.coords):
        assert "long_name" in t[name].attrs, name
        if t[name].dtype.kind in "fi" and name not in ("source_folder",):
            assert "units" in t[name].attrs, name
    assert t["slope"].dims == schema.LINE_DIMS
    assert t["intercept"].dims == schema.LINE_DIMS
    assert t["r2"].dims == schema.LINE_DIMS
    schema.check(t, schema.TRENDLINES)


# --- targets and the table -------------------------------------------------------


def test_calibration_targets_contract_and_formulas(campaign):
    _, _, t = campaign
    pts = [400.0, 500.0, 575.0]
    tg = calibration_targets(t, pts)
    assert tg["rpm"].dims == ("moisture", "mass", "point", "run")
    assert tg["pooled_rpm"].dims == ("moisture", "mass", "point")
    assert tg["baseline_rpm"].dims == ("moisture", "point", "run")
    assert tg["baseline_ref_rpm"].dims == ("point",)
    assert tg["valid"].dtype == bool
    np.testing.assert_array_equal(tg["point"], pts)
    assert tg["point"].attrs["units"] == "kPa"
    sel = dict(moisture=0.0, mass=10.0, run=1)
    line = t.sel(sel)
    nB = int(t["baseline_valid"].sum())
    for p in pts:
        raw = float(line.intercept + line.slope * p)
        vraw = float(
            line.intercept_se**2 + p**2 * line.slope_se**2 + 2 * p * line.slope_intercept_cov
        )
        Bk = t["baseline_intercept"] + t["baseline_slope"] * p
        vBk = (
            t["baseline_intercept_se"] ** 2
            + p**2 * t["baseline_slope_se"] ** 2
            + 2 * p * t["baseline_cov"]
        )
        Br, vBr = float(Bk.sel(moisture=0.0, run=1)), float(vBk.sel(moisture=0.0, run=1))
        want = raw - Br + float(Bk.mean())
        vwant = vraw + (1 - 1 / nB) ** 2 * vBr + (float(vBk.sum()) - vBr) / nB**2
        got = tg.sel(sel).sel(point=p)
        np.testing.assert_allclose(got.rpm_raw, raw)
        np.testing.assert_allclose(got.rpm_raw_se, np.sqrt(vraw))
        np.testing.assert_allclose(got.rpm, want)
        np.testing.assert_allclose(got.rpm_se, np.sqrt(vwant))
        np.testing.assert_allclose(tg.baseline_ref_rpm.sel(point=p), Bk.mean())
        np.testing.assert_allclose(tg.baseline_ref_rpm_se.sel(point=p), np.sqrt(vBk.sum()) / nB)
    # mass 0, corrected, is the reference line itself
    diff = (tg["rpm"].sel(mass=0.0) - tg["baseline_ref_rpm"]).where(tg["valid"].sel(mass=0.0))
    assert int(tg["valid"].sel(mass=0.0).sum()) == 12
    np.testing.assert_allclose(diff.fillna(0.0), 0.0, atol=1e-9)
    # free masses have no target; the pooled value is the mean of the runs
    assert not tg["valid"].sel(mass=2.5).any()
    xr.testing.assert_allclose(tg["pooled_rpm"], tg["rpm"].mean("run"))


def test_calibration_targets_stall_is_zero_with_a_se(campaign):
    _, _, t = campaign
    tg = calibration_targets(t, [150.0, 300.0, 612.5])
    heavy = tg.sel(mass=12.5, point=150.0)
    assert heavy["valid"].all() and heavy["stalled"].all()
    assert (heavy["rpm"] == 0).all() and (heavy["rpm_raw"] == 0).all()
    assert (heavy["rpm_se"] > 0).all()
    np.testing.assert_allclose(heavy["rpm_se"], t["resid_sd"].sel(mass=12.5))
    # a point between the measured pressures uses the line only
    assert (tg["regime"].sel(point=612.5) == S.NO_READING).all()
    assert tg["rpm"].sel(mass=12.5, point=612.5).notnull().all()
    assert (tg["rpm"] >= 0).where(tg["valid"]).fillna(True).all()
    assert tg["rpm"].where(~tg["valid"]).isnull().all()
    with pytest.raises(InputError):
        calibration_targets(t, [])
    with pytest.raises(InputError, match="not a sandcal trendlines"):
        calibration_targets(t[["slope", "intercept", "r2"]], [300.0])


def test_rpm_at_table(campaign):
    _, _, t = campaign
    tab = rpm_at(t, 700)
    line = t.sel(moisture=2.0, mass=10.0)
    np.testing.assert_allclose(
        tab["rpm"].sel(moisture=2.0, mass=10.0), np.clip(line.intercept + line.slope * 700, 0, None)
    )
    # free rotation reads on the run's own initial state
    np.testing.assert_allclose(
        tab["rpm"].sel(moisture=2.0, mass=2.5), t["baseline_rpm"].sel(moisture=2.0, pressure=700)
    )
    assert (tab["regime"].sel(mass=2.5) == S.FREE).all()
    np.testing.assert_allclose(tab["pooled_rpm"], tab["rpm"].mean("run"))
    assert tab["pooled_rpm"].attrs["units"] == "1/min"
    # corrected: the day's initial state swapped for the reference one
    ref700 = float(t["baseline_ref_rpm"].sel(pressure=700))
    np.testing.assert_allclose(tab["rpm_corrected"].sel(mass=2.5), ref700)
    want = line.intercept + line.slope * 700 - t["baseline_rpm"].sel(moisture=2.0, pressure=700)
    np.testing.assert_allclose(
        tab["rpm_corrected"].sel(moisture=2.0, mass=10.0), np.clip(want + ref700, 0, None)
    )
    low = rpm_at(t, 100)
    assert (low["rpm"].sel(mass=12.5) == 0).all()
