"""The calibration Dataset (``processed/calibration.nc``), built from the final
search state and described variable by variable in :mod:`.spec`."""

from __future__ import annotations

import json
import math

import numpy as np

from ..schema import Var
from . import spec
from .dem_slopes import slope_errors
from .search import State, period_for
from .settings import RAD_PER_RPM, omega
from .uncertainty import (
    MAPPINGS,
    best_mappings,
    ced_upper_limits,
    fit_mappings,
    flag_undefined,
    honest_errors,
    parameter_errors,
)

STAGE_COUPLING = (
    "stages 1 and 2 solved jointly: period eliminated analytically "
    "for each trial T_stall; bearing friction refreshed by fixed-point "
    "iteration from the no-sand runs"
)


def _variable(var: Var, data):
    attrs = {"long_name": var.long_name}
    if var.units:
        attrs["units"] = var.units
    return (var.dims, data, attrs)


def _model_vs_experiment(st: State, moist, masses, pts) -> dict:
    """The experiment, the model run closest to the final parameters (the mean
    over its bed seeds where it was run on several) and their difference, per
    (moisture, mass, point)."""
    shape = (moist.size, masses.size, pts.size)
    out = {k: np.full(shape, np.nan) for k in ("exp", "exp_se", "mod", "mod_se", "drift", "seeds")}
    used = np.full(shape, "", dtype=object)
    for t in st.problem.targets:
        i, j, k = (
            int(np.where(moist == t.moisture)[0][0]),
            int(np.where(masses == t.mass)[0][0]),
            int(np.where(pts == t.point)[0][0]),
        )
        out["exp"][i, j, k] = t.rpm
        out["exp_se"][i, j, k] = t.se
        key = (t.moisture, t.mass, t.point)
        runs, d = st.seed_runs(key) if key in st.active else ([], math.inf)
        rec = runs[0] if runs else None
        if rec is not None:
            out["mod"][i, j, k], out["mod_se"][i, j, k] = _pooled(runs)
            out["seeds"][i, j, k] = len(runs)
            out["drift"][i, j, k] = d
            used[i, j, k] = rec.key
        elif st.predict_missing and st.S is not None:
            # multi-fidelity: no fine run here, the corrected surrogate's value;
            # its error is one fine run's DEM noise (the correction's own)
            params = st.theta.params(*key, st.settings.seed, *st.settings.run_inputs(t.moisture))
            out["mod"][i, j, k] = st.predict(key, params)
            out["mod_se"][i, j, k] = st.sigma if t.mass > 0 else 0.0
            out["seeds"][i, j, k] = 0.0
            out["drift"][i, j, k] = 0.0
            used[i, j, k] = spec.SURROGATE_KEY
    diff = out["mod"] - out["exp"]
    return {
        "experiment_rpm": out["exp"],
        "experiment_rpm_se": out["exp_se"],
        "model_rpm": out["mod"],
        "model_rpm_se": out["mod_se"],
        "model_beds": out["seeds"],
        "difference": diff,
        "model_drift": out["drift"],
        "model_sim_key": used,
    }


def _pooled(runs) -> tuple[float, float]:
    """Mean steady rpm of the runs of one point on different bed seeds and its
    standard error: the larger of the runs' own errors combined and the
    seeds' scatter over sqrt(n) (one run: its own)."""
    rpm = np.array([r.result.rpm for r in runs], float)
    se = np.array([r.result.rpm_se for r in runs], float)
    own = float(np.sqrt(np.nansum(se**2))) / rpm.size
    spread = float(np.std(rpm, ddof=1) / math.sqrt(rpm.size)) if rpm.size > 1 else 0.0
    return float(rpm.mean()), max(own, spread)


def _period_from_baseline(b, bs, t, ts, c):
    """Drive period [s] for the no-sand rpm *b* ± *bs* at stall torque *t* ± *ts*,
    and its standard error (linear propagation)."""
    d_wb = 2 * math.pi / omega(b) ** 2 * RAD_PER_RPM  # |d period / d rpm|
    d_t = 2 * math.pi * c / t**2
    return period_for(b, t, c), math.hypot(d_wb * bs, d_t * ts)


def _baseline_periods(st: State, theta, se, moist, pts, runs) -> dict:
    """The drive period from each run's and each session's own no-sand baseline."""
    pr = st.problem
    per_run = np.full((pts.size, len(runs)), np.nan)
    per_run_se = np.full((pts.size, len(runs)), np.nan)
    for k, p in enumerate(pts):
        t, ts = theta.t_stall[p], se[("t_stall", p)]
        c = st.S.c(p) if st.S else 0.0
        for j, r in enumerate(runs):
            if (p, r) in pr.base_run:
                b, bs = pr.base_run[(p, r)]
                per_run[k, j], per_run_se[k, j] = _period_from_baseline(b, bs, t, ts, c)
    per_ses = np.full((moist.size, pts.size, len(runs)), np.nan)
    per_ses_se = np.full_like(per_ses, np.nan)
    for (mo, p, r), (b, bs) in pr.base_session.items():
        if r not in runs or b <= 0:
            continue
        i, k, j = int(np.where(moist == mo)[0][0]), int(np.where(pts == p)[0][0]), runs.index(r)
        t, ts = theta.t_stall[p], se[("t_stall", p)]
        c = st.S.c(p) if st.S else 0.0
        per_ses[i, k, j], per_ses_se[i, k, j] = _period_from_baseline(b, bs, t, ts, c)
    flat = per_ses.transpose(1, 0, 2).reshape(pts.size, -1)
    ses_spread = np.full(pts.size, np.nan)
    for k in range(pts.size):
        v = flat[k][np.isfinite(flat[k])]
        if v.size > 1:
            ses_spread[k] = float(np.std(v, ddof=1))
    return {
        "period_run": per_run,
        "period_run_se": per_run_se,
        "period_run_spread": (
            np.nanstd(per_run, axis=1, ddof=1) if len(runs) > 1 else np.full(pts.size, np.nan)
        ),
        "period_session": per_ses,
        "period_session_se": per_ses_se,
        "period_session_spread": ses_spread,
    }


def _bulk(theta, se, settings, moist) -> dict:
    """The bulk density per moisture: calibrated (with its error) or the input."""
    cal = np.array([m in theta.bulk for m in moist])
    prior = np.array([settings.bulk_for(m) for m in moist])
    return {
        "bulk_density": np.array([theta.bulk.get(m, settings.bulk_for(m)) for m in moist]),
        "bulk_density_se": np.array([se.get(("bulk", m), 0.0) for m in moist]),
        "bulk_density_prior": prior,
        "bulk_density_calibrated": cal.astype(int),
        "bulk_density_mass_exponent": np.array([settings.mass_exponent(m) for m in moist]),
    }


def _simulations(recs) -> dict:
    """One entry per simulation used, along ``sim``."""
    text = dict(dtype=object)
    return {
        "sim_key": np.array([r.key for r in recs], **text),
        "sim_mass": np.array([r.params.mass for r in recs]),
        "sim_ced": np.array([r.params.ced for r in recs]),
        "sim_period": np.array([r.params.period for r in recs]),
        "sim_t_stall": np.array([r.params.t_stall for r in recs]),
        "sim_seed": np.array([r.params.seed for r in recs]),
        "sim_bulk_density": np.array([r.params.bulk_density for r in recs]),
        "sim_dt_scale": np.array([r.params.dt_scale for r in recs]),
        "sim_rpm": np.array([r.result.rpm for r in recs], float),
        "sim_rpm_se": np.array([r.result.rpm_se for r in recs], float),
        "sim_sand_torque": np.array([r.result.sand_torque for r in recs], float),
        "sim_steady": np.array([int(bool(r.result.steady)) for r in recs]),
        "sim_status": np.array([r.result.status for r in recs], **text),
        "sim_reason": np.array([r.result.reason or "" for r in recs], **text),
        "sim_stage": np.array([r.stage for r in recs], **text),
        "sim_cached": np.array([int(r.cached) for r in recs]),
        "sim_retry_of": np.array([r.retry_of for r in recs], **text),
        "sim_targets": np.array(
            [";".join(f"{mo:g}:{m:g}:{p:g}" for mo, m, p in sorted(r.tags)) for r in recs], **text
        ),
    }


def _mappings(fits: dict) -> dict:
    """Coefficients, their errors, AIC and formula of every fitted mapping."""
    out = {}
    for name, (res, models) in fits.items():
        cf = np.full((len(models), 3), np.nan)
        cs = np.full((len(models), 3), np.nan)
        aic = np.full(len(models), np.nan)
        for i, mname in enumerate(models):
            r = res[mname]
            if r is None:
                continue
            vals, errs, _, a = r
            off = 1 if mname == "proportional" else 0
            cf[i, off : off + len(vals)] = vals
            cs[i, off : off + len(vals)] = errs
            aic[i] = a
        out[f"{name}_fit_coef"] = cf
        out[f"{name}_fit_coef_se"] = cs
        out[f"{name}_fit_aic"] = aic
        out[f"{name}_fit_formula"] = np.array([MAPPINGS[m][0] for m in models], dtype=object)
    return out


def _failed(recs) -> list[dict]:
    return [
        {
            "key": r.key,
            "params": r.params.as_dict(),
            "reason": r.result.reason,
            "retried": any(o.retry_of == r.key for o in recs),
        }
        for r in recs
        if not r.ok
    ]


def assemble(st: State, wall_s: float, study=None):
    """Build the calibration Dataset from the final search state.

    Parameters
    ----------
    st : State
        The search after its last phase.
    wall_s : float
        Wall time of the whole calibration [s].
    study : sandcal.io.labdata.Study, optional
        The study's own calibration, stored beside the result for comparison
        (``study_period``, ``study_ced`` and two attributes); NaN without it.
    """
    import xarray as xr

    pr = st.problem
    theta, se, chi = parameter_errors(st)
    se, surrogate_error = honest_errors(st, theta, se)
    surrogate_se = dict(se)
    dem_se = slope_errors(st, st.dem_slopes, chi)  # Settings.dem_errors; {} without it
    se.update(dem_se)  # the DEM's own slopes replace the surrogate's
    at_bound = flag_undefined(theta, se, st.settings)
    upper = ced_upper_limits(st, theta, chi)
    pts = np.array(pr.points)
    moist = np.array(pr.moistures)
    masses = np.array(sorted({m for ms in pr.masses.values() for m in ms}))
    runs = sorted({r for (_, r) in pr.base_run})
    recs = sorted(
        st.runner.records.values(),
        key=lambda r: (r.stage, r.params.mass, r.params.ced, r.params.period, r.params.seed),
    )
    table = _model_vs_experiment(st, moist, masses, pts)
    fits = fit_mappings(theta, se, pts, moist)
    s_period, s_ced = (study.period, study.ced) if study is not None else ({}, {})
    values = {
        "period": np.array([theta.period[p] for p in pts]),
        "period_se": np.array([se[("period", p)] for p in pts]),
        "t_stall": np.array([theta.t_stall[p] for p in pts]),
        "t_stall_se": np.array([se[("t_stall", p)] for p in pts]),
        "friction_coefficient": np.array([st.S.c(p) if st.S else np.nan for p in pts]),
        "ced": np.array([theta.ced[m] for m in moist]),
        "ced_se": np.array([se[("ced", m)] for m in moist]),
        "ced_upper_95": np.array([upper.get(m, np.nan) for m in moist]),
        **_bulk(theta, se, st.settings, moist),
        **_baseline_periods(st, theta, se, moist, pts, runs),
        "baseline_ref_rpm": np.array([pr.base[p] for p in pts]),
        **table,
        "study_period": np.array([s_period.get(float(p), np.nan) for p in pts]),
        "study_ced": np.array([s_ced.get(float(m), np.nan) for m in moist]),
        **_simulations(recs),
        **_mappings(fits),
    }
    coord_values = {
        spec.POINT: pts,
        "moisture": moist,
        "mass": masses,
        "run": np.array(runs, dtype=int),
        spec.SIM: np.arange(len(recs)),
        spec.COEF: ["a", "b", "c"],
    }
    coords = {k: _variable(spec.COORDS[k], v) for k, v in coord_values.items()}
    for name, (_, models) in fits.items():
        coords.update({k: _variable(v, list(models)) for k, v in spec.mapping_coords(name).items()})
    ds = xr.Dataset(
        {k: _variable(v, values[k]) for k, v in spec.CALIBRATION.items()}, coords=coords
    )
    ds.attrs.update(_attrs(st, table["difference"], recs, at_bound, chi, fits, wall_s, study))
    # the surrogate's prequential error that the errors count (Settings.error_draws), by moisture
    ds.attrs["surrogate_error_rpm"] = json.dumps({f"{m:g}": v for m, v in surrogate_error.items()})
    if dem_se:  # the errors the DEM slopes replaced, and theirs
        ds.attrs["dem_slope_errors"] = json.dumps(
            {f"{n} {m:g}": {"dem": v, "surrogate": surrogate_se[n, m]}
             for (n, m), v in sorted(dem_se.items())}
        )  # fmt: skip
    if st.dem_polish:  # Settings.dem_polish: each moisture's move, kept or not
        ds.attrs["dem_polish"] = json.dumps({f"{m:g}": v for m, v in st.dem_polish.items()})
    return ds


def _attrs(st: State, diff, recs, at_bound, chi, fits, wall_s, study) -> dict:
    fin = np.isfinite(diff)
    failed = _failed(recs)
    return {
        "title": "sandcal calibration",
        "rms_difference": float(np.sqrt(np.mean(diff[fin] ** 2))) if fin.any() else float("nan"),
        "max_abs_difference": float(np.max(np.abs(diff[fin]))) if fin.any() else float("nan"),
        "n_points": int(fin.sum()),
        "n_simulations_new": int(st.runner.n_new),
        "n_simulations_cached": int(sum(r.cached for r in recs)),
        "n_simulations_used": len(recs),
        "n_failed": len(failed),
        "at_search_bound": json.dumps(at_bound),
        "failed_runs": json.dumps(failed),
        "dem_noise_rpm": float(st.sigma),
        "tolerance_rpm": float(st.settings.tol_sigma * st.sigma),
        "chi2_reduced": json.dumps({str(k): v for k, v in chi.items()}),
        "best_mapping": json.dumps(best_mappings(fits)),
        "simulation_wall_s": float(st.runner.wall_s),
        "calibration_wall_s": float(wall_s),
        "simulator_identity": json.dumps(st.runner.identity, default=str),
        "stage_coupling": STAGE_COUPLING,
        "study_rms_difference": study.rms_difference if study else float("nan"),
        "study_max_abs_difference": study.max_abs_difference if study else float("nan"),
        "settings": json.dumps(st.settings.__dict__),
        "verify_moved_rpm": float(st.verify_moved),
        "verify_round": int(st.verify_round),
        "verify_chi2": json.dumps([float(c) for c in st.verify_chi2]),
        "verify_backtracks": json.dumps([int(k) for k in st.verify_backtracks]),
        "verify_set_reruns": json.dumps(
            {f"{m:g}": [int(r) for r in rs] for m, rs in st.verify_set_reruns.items()}
        ),
        "verify_stage_rounds": json.dumps({f"{m:g}": int(r) for m, r in st.verify_stages.items()}),
        "verify_stage_chi2": json.dumps(
            [{f"{m:g}": float(c) for m, c in sorted(d.items())} for d in st.verify_stage_chi2]
        ),
        "verify_combine_drift_rpm": float(st.verify_combine_drift),
        "verify_stage_sets": json.dumps(
            {
                f"{m:g}": {"runs": v["runs"], "chi2": float(v["chi2"])}
                for m, v in st.verify_stage_sets.items()
            }
        ),
        "n_unverified": _unverified(st),
    }


def _unverified(st: State) -> int:
    """Points with sand in the table whose run is not at the reported parameters."""
    return sum(1 for key in st.active if key[1] > 0 and st.best_record(key)[1] > 0.0)
