"""Uncertainties of the calibrated parameters and the mappings fitted to them.

The standard errors come from linear error propagation of every target's
error (target se and DEM noise) through the whole solve, scaled by
``sqrt(max(1, reduced chi^2))`` of each stage; with ``Settings.error_draws``
each is at least its spread over a parametric bootstrap that also counts the
surrogate's own measured prediction error (:func:`bootstrap_errors`). The mappings ``period(p)``,
``T_stall(p)`` and ``CED(moisture)`` are weighted least-squares fits ranked by AIC.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import replace

import numpy as np

from .search import State, _minimize_1d, solve, wet_objective

log = logging.getLogger(__name__)


def parameter_errors(st: State):
    """Standard errors of T_stall(p), period(p), CED(moisture) and the calibrated
    bulk densities by linear error propagation of every target's error (target
    se and DEM noise) and of each bulk-density prior through the whole solve,
    scaled by sqrt(max(1, reduced chi^2)) of each stage."""
    y, ybase, sig = st.weights()
    sets = st.settings
    limit = st.ced_limit()
    if st.theta_fixed:  # verified: the answer the table was run at
        theta = st.theta
    else:
        theta = solve(st.problem, st.S, y, ybase, sig, sets, st.theta, st.wet_open, ced_hi=limit)
    for m, e in theta.ced.items():
        if m > 0 and 0.99 * limit <= e < 0.99 * sets.ced_max:
            log.warning(
                "CED at %g %% is at the trust region's limit (%g J/m^3, %g times the largest "
                "CED run): no run has been made at this CED, the surrogate extrapolates to it; "
                "a verification round (--verify-rounds 1 or more) runs the points there and "
                "lets the search go further",
                m,
                limit,
                sets.ced_trust,
            )
    names = [("t_stall", p) for p in st.problem.points] + [("period", p) for p in st.problem.points]
    names += [("ced", m) for m in st.problem.moistures]
    bulk_m = [m for m in st.problem.moistures if m in theta.bulk]
    names += [("bulk", m) for m in bulk_m]

    def vec(th):
        return np.array([getattr(th, n)[k] for n, k in names])

    def solved(yy, bb, settings=sets):
        return vec(solve(st.problem, st.S, yy, bb, sig, settings, theta, st.wet_open, True))

    def shifted(d, key, h):
        out = dict(d)
        out[key] += h
        return out

    v0 = vec(theta)
    var = np.zeros(v0.size)
    # central differences of the solution w.r.t. each target and each baseline,
    # weighted by that input's standard error
    for key in list(y):
        h = 0.25 * sig[key]
        d = (solved(shifted(y, key, h), ybase) - solved(shifted(y, key, -h), ybase)) / (2 * h)
        var += (d * sig[key]) ** 2
    for p in st.problem.points:
        h = 0.25 * max(st.problem.base_se[p], 1e-3)
        d = (solved(y, shifted(ybase, p, h)) - solved(y, shifted(ybase, p, -h))) / (2 * h)
        var += (d * st.problem.base_se[p]) ** 2
    for m in bulk_m:  # each prior is a datum of standard error bulk_prior_rel * centre
        sd = sets.bulk_prior_rel * sets.bulk_for(m)
        h = 0.25 * sd

        def moved(dh, m=m):
            return replace(sets, bulk_density={**sets.bulk_density, m: sets.bulk_for(m) + dh})

        d = (solved(y, ybase, moved(h)) - solved(y, ybase, moved(-h))) / (2 * h)
        var += (d * sd) ** 2
    se = np.sqrt(var)
    # chi^2 per stage on the surrogate at the solution
    chi = {}
    dry = [k for k in y if k[0] == 0.0 and k[1] > 0]

    def prior(m):  # a calibrated bulk density's prior counts as a datum and a parameter
        return [sets.bulk_prior_z(m, theta.bulk[m])] if m in theta.bulk else []

    chi["dry"] = chi2(
        st, theta, dry, y, sig, n_par=len(st.problem.points) + len(prior(0.0)), extra=prior(0.0)
    )
    for m in st.problem.moistures:
        if m > 0:
            keys = [k for k in y if k[0] == m and k[1] > 0]
            chi[m] = chi2(st, theta, keys, y, sig, n_par=1 + len(prior(m)), extra=prior(m))
    out = {}
    for (n, k), s in zip(names, se, strict=True):
        stage = "dry" if n in ("t_stall", "period") or k == 0.0 else k
        scale = math.sqrt(max(1.0, chi.get(stage, 1.0)))
        if n == "ced" and k == 0.0:
            s = 0.0
        out[(n, k)] = float(s * scale)
    return theta, out, chi


def prequential_rows(batches, fit, min_train: int = 10) -> list[tuple]:
    """The surrogate's predictions of runs it had not seen (Dawid's
    prequential check): rows ``(moisture, mass, point, run rpm, predicted rpm,
    new bed)``. *batches* are the runs in the order they were made, cut into
    batches; each run with sand of a batch (not a replicate) is predicted by
    ``fit(runs before the batch)``, a surrogate, once *min_train* runs with sand
    were made. ``new bed``: no earlier run had that moisture's CED and bulk
    density."""
    rows, seen, beds = [], [], set()

    def bed(q, mo):
        return (mo, round(q.ced, 3), round(q.bulk_density, 3))

    for batch in batches:
        if sum(r.ok and r.params.mass > 0 for r in seen) >= min_train:
            S = fit(list(seen))
            for r in batch:
                if not r.ok or r.params.mass <= 0 or r.replicate_of:
                    continue
                q = r.params
                for mo, m, p in sorted(r.tags):
                    pred = S.rpm(mo, m, q.ced, q.period, q.t_stall, p, q.bulk_density)
                    rows.append((mo, m, p, r.result.rpm, pred, bed(q, mo) not in beds))
        seen.extend(batch)
        beds |= {bed(r.params, mo) for r in batch for mo, m, _ in r.tags if m > 0}
    return rows


def prequential_error(st: State, min_train: int = 10) -> dict:
    """The surrogate's error on runs it had not seen, per moisture with sand
    [1/min]: ``1.4826 * median |prediction - run|`` (a robust scale: one early
    extrapolation can miss by 400 rpm) over :func:`prequential_rows`, whose
    batches are the consecutive runs of one phase, in the order they were
    asked for. A moisture with fewer than 3 such predictions is left out
    (``benchmarks/surrogate.md`` measures the same on a cache's timeline)."""
    recs = list(st.runner.records.values())  # in the order they were asked for
    batches = [list(g) for _, g in itertools.groupby(recs, key=lambda r: r.stage)]
    rows = prequential_rows(
        batches, lambda seen: st.fit(sorted(seen, key=lambda r: r.key))[0], min_train
    )
    miss = {}
    for mo, _, _, rpm, pred, _ in rows:
        miss.setdefault(mo, []).append(abs(pred - rpm))
    return {mo: 1.4826 * float(np.median(d)) for mo, d in sorted(miss.items()) if len(d) >= 3}


def bootstrap_errors(st: State, theta, draws: int, surrogate_rpm: dict, seed: int = 1) -> dict:
    """Each parameter's standard deviation over *draws* solves (global, on the
    surrogate, from *theta*) with the targets and the no-sand baselines redrawn
    from their errors, every point with sand also shifted by the surrogate's
    prediction error at its moisture (*surrogate_rpm*, [1/min]): a kink or a
    second minimum of the objective shows here, where a linear propagation
    steps over it. Keys as :func:`parameter_errors`' (the 0 % CED: 0)."""
    y, ybase, sig = st.weights()
    lim = st.ced_limit()
    rng = np.random.default_rng(seed)
    got = []
    for _ in range(int(draws)):
        ys = {
            k: v + rng.normal() * math.hypot(sig[k], surrogate_rpm.get(k[0], 0.0) * (k[1] > 0))
            for k, v in y.items()
        }
        yb = {p: v + rng.normal() * st.problem.base_se[p] for p, v in ybase.items()}
        th = solve(st.problem, st.S, ys, yb, sig, st.settings, theta, st.wet_open, ced_hi=lim)
        got.append(th)
    out = {}
    for name in ("t_stall", "period", "ced", "bulk"):
        for k in getattr(theta, name):
            v = [getattr(th, name).get(k, math.nan) for th in got]
            out[(name, k)] = 0.0 if name == "ced" and k == 0.0 else float(np.std(v, ddof=1))
    return out


def honest_errors(st: State, theta, se: dict) -> tuple[dict, dict]:
    """*se* (:func:`parameter_errors`) with each error at least its bootstrap
    spread (:func:`bootstrap_errors`, ``Settings.error_draws`` draws, the
    surrogate's :func:`prequential_error`); also returns that error by moisture.
    ``error_draws`` 0: *se* as it is."""
    draws = st.settings.error_draws
    if draws < 2 or st.S is None:
        return se, {}
    pre = prequential_error(st)
    boot = bootstrap_errors(st, theta, draws, pre)
    return {k: max(v, boot.get(k, 0.0)) for k, v in se.items()}, pre


def _model_rpm(st, theta, k) -> float:
    """The model's rpm at target *k* for :func:`chi2`."""
    if st.theta_fixed:
        runs, drift = st.seed_runs(k)
        if runs and drift == 0.0:
            return float(np.mean([r.result.rpm for r in runs]))
    return st.S.rpm(
        k[0],
        k[1],
        theta.ced.get(k[0], 0.0),
        theta.period[k[2]],
        theta.t_stall[k[2]],
        k[2],
        st.settings.bed_density(k[0], k[1], theta.bulk.get(k[0], st.settings.bulk_for(k[0]))),
    )


def chi2(st, theta, keys, y, sig, n_par, extra=()):
    """Reduced chi^2 of *keys* at *theta*; *extra* are further standardized
    residuals (a prior) that count as data. The model is the surrogate, but
    for a verified answer (``st.theta_fixed``) it is the table: the mean of a
    point's runs at the parameters they were made at (the surrogate only
    where a point has none), so the chi^2, and the errors it scales, are
    those of the model at its answer, not of the surrogate's view of it."""
    if not keys:
        return 1.0
    r = [((_model_rpm(st, theta, k) - y[k]) / sig[k]) ** 2 for k in keys]
    r += [z * z for z in extra]
    dof = max(len(r) - n_par, 1)
    return float(sum(r) / dof)


MAPPINGS = {
    "linear": ("a + b*x", lambda x, a, b: a + b * x, 2),
    "reciprocal": ("a + b/x", lambda x, a, b: a + b / x, 2),
    "exponential": ("a*exp(-x/b) + c", lambda x, a, b, c: a * np.exp(-x / b) + c, 3),
    "proportional": ("b*x", lambda x, b: b * x, 1),
}


def fit_mapping(x, y, se, models):
    """Weighted least-squares fits of ``y(x)`` for each model name.

    Returns a dict name -> (coef, coef_se, chi2, aic) or None where the model has
    as many parameters as points (AIC = chi2 + 2k).
    """
    import warnings

    from scipy.optimize import OptimizeWarning, curve_fit

    x = np.asarray(x, float)
    y = np.asarray(y, float)
    se = np.maximum(np.asarray(se, float), 1e-12)
    out = {}
    for name in models:
        _, f, k = MAPPINGS[name]
        if x.size <= k:
            out[name] = None
            continue
        if name == "linear":
            p0 = np.polyfit(x, y, 1)[::-1]
        elif name == "reciprocal":
            p0 = np.polyfit(1 / x, y, 1)[::-1]
        elif name == "exponential":
            p0 = [y[0] - y[-1], (x[-1] - x[0]) / 2, y[-1]]
        else:
            p0 = [float(np.sum(x * y) / np.sum(x * x))]
        try:
            with warnings.catch_warnings():
                # a degenerate fit returns an infinite covariance; reported as NaN below
                warnings.simplefilter("ignore", OptimizeWarning)
                coef, cov = curve_fit(f, x, y, p0=p0, sigma=se, absolute_sigma=True, maxfev=20000)
        except (RuntimeError, ValueError):
            out[name] = None
            continue
        cov = np.where(np.isfinite(cov), cov, np.nan)
        chi2 = float(np.sum(((f(x, *coef) - y) / se) ** 2))
        out[name] = (coef, np.sqrt(np.diag(cov)), chi2, chi2 + 2 * k)
    return out


#: Units of each mapping's coefficients (a, b, c), from the units of y and x.
COEF_UNITS = {
    "linear": ("{y}", "{y}/{x}", None),
    "reciprocal": ("{y}", "{y} {x}", None),
    "exponential": ("{y}", "{x}", "{y}"),
    "proportional": (None, "{y}/{x}", None),
}

#: The mappings fitted to each parameter: (x [units], y [units], model names).
MAPPED = {
    "period": ("kPa", "s", ("linear", "reciprocal", "exponential")),
    "t_stall": ("kPa", "N m", ("linear",)),
    "ced": ("percent", "J/m^3", ("proportional", "linear")),
}


def coef_units(name: str) -> str:
    """The units of ``<name>_fit_coef``: one entry per model and coefficient, as
    ``model: a [s], b [s/kPa]; ...`` (they differ between the models)."""
    x, y, models = MAPPED[name]
    parts = []
    for m in models:
        cs = [
            f"{c} [{u.format(x=x, y=y)}]"
            for c, u in zip("abc", COEF_UNITS[m], strict=True)
            if u is not None
        ]
        parts.append(f"{m}: {', '.join(cs)}")
    return "; ".join(parts)


def fit_mappings(theta, se, pts, moist) -> dict:
    """name -> (``fit_mapping`` result, model names) for period, t_stall and ced."""
    wet = [m for m in moist if m > 0]
    data = {
        "period": (pts, [theta.period[p] for p in pts], [se[("period", p)] for p in pts]),
        "t_stall": (pts, [theta.t_stall[p] for p in pts], [se[("t_stall", p)] for p in pts]),
        "ced": (moist[moist > 0], [theta.ced[m] for m in wet], [se[("ced", m)] for m in wet]),
    }
    out = {}
    for name, (x, yv, ys) in data.items():
        models = MAPPED[name][2]
        out[name] = (fit_mapping(x, yv, ys, models), models)
    return out


def best_mappings(fits: dict) -> dict:
    """name -> the model with the lowest AIC ('' where none could be fitted)."""
    best = {}
    for name, (res, _models) in fits.items():
        cands = [(r[3], m) for m, r in res.items() if r is not None]
        best[name] = min(cands)[1] if cands else ""
    return best


def flag_undefined(theta, se: dict, settings) -> list[str]:
    """Set to NaN the standard errors that are undefined (a CED at a search bound,
    a parameter the solve did not move); return what was flagged, for the
    ``at_search_bound`` attribute."""
    at_bound = []
    for m, e in theta.ced.items():
        if m > 0 and e >= 0.99 * settings.ced_max:
            log.warning(
                "CED at %g %% is at the search bound (%g J/m^3): the fit takes the most "
                "cohesion the search allows (the model slows the paddle too little below it, "
                "or its response to CED is flat or jumps there); its standard error is undefined",
                m,
                settings.ced_max,
            )
            se[("ced", m)] = float("nan")
            at_bound.append(f"ced {m:g} %")
        elif m > 0 and e <= 1e-3 * settings.ced_max:
            log.warning(
                "CED at %g %% is at the lower search bound (%g J/m^3): no cohesion "
                "improves the fit (the model's response to CED is flat or jumps, e.g. "
                "between stalling and clearing the sand); its standard error is undefined",
                m,
                e,
            )
            se[("ced", m)] = float("nan")
            at_bound.append(f"ced {m:g} % (lower bound)")
    for m, b in theta.bulk.items():
        centre = settings.bulk_for(m)
        lo, hi = (f * centre for f in settings.bulk_bounds)
        if b <= lo * 1.005 or b >= hi * 0.995:
            log.warning(
                "bulk density at %g %% is at a search bound (%.0f kg/m^3, bounds %.0f-%.0f): "
                "its standard error is undefined",
                m,
                b,
                lo,
                hi,
            )
            se[("bulk", m)] = float("nan")
            at_bound.append(f"bulk_density {m:g} %")
    for (name, key), v in list(se.items()):
        fixed = name == "ced" and key == 0.0  # CED = 0 for dry sand by definition
        if not fixed and np.isfinite(v) and v <= 0.0:
            # the solution did not move under any perturbation of the targets: the
            # model's response is flat or jumps (e.g. stall vs clearing) near it
            log.warning(
                "%s at %g: the model's response is flat or discontinuous there, so its "
                "standard error is undefined (reported as NaN)",
                name,
                key,
            )
            se[(name, key)] = float("nan")
            at_bound.append(f"{name} {key:g} (undefined error)")
    return at_bound


#: Increase of the stage-3 objective that bounds a one-sided 95 % interval (chi^2_1)
DELTA_95_ONE_SIDED = 2.706


def ced_upper_limits(st: State, theta, chi: dict) -> dict:
    """moisture -> one-sided 95 % upper limit of the CED [J/m^3], where the CED
    lies at its lower bound (0: no cohesion improves the fit).

    Profile of the stage-3 objective on the surrogate: at each trial CED the
    bulk density (where calibrated) is re-optimized; the limit is where the
    profile has risen by ``DELTA_95_ONE_SIDED * max(1, chi^2_reduced)`` above
    its value at the estimate. ``ced_max`` where it never rises that far
    within the search range (the data do not bound the CED at all)."""
    from scipy.optimize import brentq

    sets = st.settings
    y, _, sig = st.weights()
    out = {}
    for m, e0 in theta.ced.items():
        if m <= 0 or e0 > 1e-3 * sets.ced_max:
            continue
        keys = [k for k in y if k[0] == m and k[1] > 0]
        if not keys:
            continue
        f = wet_objective(st.S, y, sig, sets, m, keys, theta.period, theta.t_stall)
        prior = sets.bulk_for(m)
        lo, hi = (math.log(b) for b in sets.bulk_bounds)

        def profile(e, f=f, prior=prior, m=m, lo=lo, hi=hi):
            if not sets.bulk_calibrated(m):
                return f(e, prior)
            u = _minimize_1d(lambda u: f(e, prior * math.exp(u)), lo, hi, n_scan=15)
            return f(e, prior * math.exp(u))

        f0 = profile(e0)
        thr = DELTA_95_ONE_SIDED * max(1.0, chi.get(m, 1.0))
        xs = np.linspace(math.log1p(e0 / 100.0), math.log1p(sets.ced_max / 100.0), 40)
        limit = sets.ced_max
        prev = xs[0]
        for x in xs[1:]:
            if profile(100.0 * math.expm1(x)) - f0 > thr:
                level = f0 + thr
                x_up = brentq(
                    lambda v, level=level: profile(100.0 * math.expm1(v)) - level,
                    prev,
                    x,
                    xtol=1e-3,
                )
                limit = 100.0 * math.expm1(x_up)
                break
            prev = x
        out[m] = float(limit)
        log.warning(
            "CED at %g %% is consistent with 0: below %.0f J/m^3 (one-sided 95 %%)", m, limit
        )
    return out
