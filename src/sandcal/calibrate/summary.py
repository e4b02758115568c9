"""A short text summary of a calibration Dataset: what a person sees at the
end of ``sandcal calibrate`` (as :func:`sandcal.fit.summary` is for the fit)."""

from __future__ import annotations

import json
import math

import numpy as np
import xarray as xr

from .settings import BULK_REFERENCE_MASS


def _pm(v, e, fmt):
    return f"{v:{fmt}} ± {e:<{fmt}}"


def _study(v, fmt):
    return f"{v:{fmt}}" if math.isfinite(v) else "-"


def _study_value(ds, name, **sel) -> float:
    return float(ds[name].sel(**sel)) if name in ds else math.nan


def _bulk_text(s) -> str:
    """``1234 ± 56 (prior 1300)`` where calibrated, ``1550 (input)`` else."""
    if "bulk_density" not in s:
        return "-"
    b = float(s.bulk_density)
    if b <= 0:
        return "default (input)"
    k = float(s.bulk_density_mass_exponent) if "bulk_density_mass_exponent" in s else 0.0
    law = f" x (m/{BULK_REFERENCE_MASS:g} kg)^{k:g}" if k else ""
    if int(s.bulk_density_calibrated):
        prior = float(s.bulk_density_prior)
        return f"{_pm(b, float(s.bulk_density_se), '.0f')}{law} (prior {prior:.0f})"
    return f"{b:.0f}{law} (input)"


#: The relative standard error a moist CED should reach (issue 9's goal):
#: above it the summary says the CED is only loosely identified.
CED_RSE_GOAL = 0.25


def identification_notes(ds: xr.Dataset) -> list[str]:
    """In words, per moisture: a CED the data cannot identify, and the data that would.

    Three cases, each moist CED at most one note:

    * at its lower bound (0) with a one-sided 95 % upper limit (``ced_upper_95``);
    * inside the search range, but within one standard error of 0 (relative
      standard error >= 1): not identified;
    * a relative standard error above :data:`CED_RSE_GOAL`: identified only loosely.
    """
    notes = []
    settings = json.loads(ds.attrs.get("settings", "{}"))
    for m in ds["moisture"].values:
        if m <= 0:
            continue
        s = ds.sel(moisture=m)
        cal = "bulk_density_calibrated" in s and int(s.bulk_density_calibrated)
        why = (
            "the points at this moisture cannot tell cohesion from a looser bed: "
            "a measured bulk density of this sand (your labdata/bulk_density.csv with "
            "--fixed-bulk-density) or points at more masses near the first contact would"
            if cal
            else "the model's rpm does not respond to the CED at these points: "
            "points at more masses between free running and stall would"
        )
        up = float(s.ced_upper_95) if "ced_upper_95" in s else math.nan
        ced, se = float(s.ced), float(s.ced_se)
        if math.isfinite(up):
            if up >= 0.99 * float(settings.get("ced_max", math.inf)):
                bound = "the points do not bound it within the search range"
            else:
                bound = f"below {up:.0f} J/m^3 at 95 % (one-sided)"
            notes.append(
                f"CED at {m:g} % is not identified: consistent with 0, {bound}; {why} identify it."
            )
        elif ced > 0 and math.isfinite(se) and se >= ced:
            notes.append(
                f"CED at {m:g} % is not identified: {ced:.0f} ± {se:.0f} J/m^3 is within one "
                f"standard error of 0 (relative standard error {se / ced:.0%}); {why} identify it."
            )
        elif ced > 0 and math.isfinite(se) and se > CED_RSE_GOAL * ced:
            notes.append(
                f"CED at {m:g} % is identified only loosely: relative standard error "
                f"{se / ced:.0%} (the aim is {CED_RSE_GOAL:.0%} or less); {why} narrow it."
            )
    return notes


def fidelity_notes(ds: xr.Dataset) -> list[str]:
    """For a multi-fidelity calibration: what the model column is made of, and
    the fine-to-coarse torque ratio per moisture and mass."""
    a = ds.attrs
    if "fidelity" not in a:
        return []
    n_sur = int(a.get("n_model_from_surrogate", 0))
    ratio = json.loads(a.get("fine_log_ratio", "{}"))
    text = ", ".join(
        f"{k.replace(':', ' %/')} kg x{math.exp(v):.2f}"
        for k, v in sorted(ratio.items(), key=lambda kv: tuple(map(float, kv[0].split(":"))))
    )
    groups = {
        (float(mo), float(m))
        for mo in ds["moisture"].values
        for m in ds["mass"].values
        if m > 0 and bool(np.isfinite(ds["experiment_rpm"].sel(moisture=mo, mass=m)).any())
    }
    have = {tuple(float(x) for x in k.split(":")) for k in ratio}
    missing = sorted(groups - have)
    lack = (
        [
            "NOT CORRECTED (no fine run; the coarse torque): "
            + ", ".join(f"{mo:g} %/{m:g} kg" for mo, m in missing)
            + " — the answer mixes the two models; run again with more --fine-runs"
        ]
        if missing
        else []
    )
    return lack + [
        f"{a['fidelity']}; {n_sur} of {a['n_points']} model values are the corrected "
        f"surrogate's, not runs ({a.get('coarse_preset', '?')} calibration: "
        f"{a.get('coarse_n_simulations', '?')} runs)",
        f"fine / coarse sand torque per moisture and mass: {text}",
    ]


def contact_notes(ds: xr.Dataset) -> list[str]:
    """One line naming the sand contact law per moisture, where the
    calibration gave a moisture its own (``Settings.sand_contact``)."""
    from .settings import calibration_sand

    parts = [
        f"{mo:g} %: " + ", ".join(f"{k} {v:g}" for k, v in sand)
        for mo, sand in calibration_sand(ds).items()
    ]
    if not parts:
        return []
    return ["sand contact law per moisture (the model's elsewhere): " + "; ".join(parts)]


def summary(ds: xr.Dataset) -> str:
    """The calibrated parameters beside the study's, the best mappings, model
    against experiment, the DEM runs and any failed run, as text."""
    lines = [f"{'point [kPa]':>12} {'period [s]':>18} {'T_stall [N m]':>18} {'study period':>14}"]
    for p in ds["point"].values:
        s = ds.sel(point=p)
        lines.append(
            f"{p:12g} {_pm(float(s.period), float(s.period_se), '.4f'):>18}"
            f" {_pm(float(s.t_stall), float(s.t_stall_se), '.3f'):>18}"
            f" {_study(_study_value(ds, 'study_period', point=p), '.2f'):>14}"
        )
    lines.append(
        f"{'moisture [%]':>12} {'CED [J/m^3]':>18} {'study CED':>14} {'bulk density [kg/m^3]':>24}"
    )
    for m in ds["moisture"].values:
        s = ds.sel(moisture=m)
        lines.append(
            f"{m:12g} {_pm(float(s.ced), float(s.ced_se), '.0f'):>18}"
            f" {_study(_study_value(ds, 'study_ced', moisture=m), '.0f'):>14} {_bulk_text(s):>24}"
        )
    lines += identification_notes(ds)
    a = ds.attrs
    slopes = json.loads(a.get("dem_slope_errors", "{}"))
    if slopes:
        lines.append(
            "moist errors from the DEM's own slopes (--dem-errors), in place of the surrogate's: "
            + ", ".join(
                f"{k.replace('ced', 'CED')} %: ± {v['dem']:.4g} (surrogate ± {v['surrogate']:.4g})"
                for k, v in slopes.items()
            )
        )
    moves = json.loads(a.get("dem_polish", "{}"))
    if moves:
        lines.append(
            "DEM polish (--dem-polish; the drive and the bed held): "
            + ", ".join(
                f"CED {k} % {v['from']:.0f} -> {v['to']:.0f} J/m^3, chi-square of its runs "
                f"{v['chi2_before']:.1f} -> {v['chi2_after']:.1f} "
                + ("(kept)" if v["kept"] else "(not kept: the answer's runs fit better)")
                for k, v in moves.items()
            )
        )
    lines += contact_notes(ds)
    best = json.loads(a.get("best_mapping", "{}"))
    if best:
        lines.append(
            "best mappings by AIC: " + ", ".join(f"{k}: {v}" for k, v in best.items() if v)
        )
    s_rms = float(a.get("study_rms_difference", math.nan))
    s_max = float(a.get("study_max_abs_difference", math.nan))
    study = f" (study: RMS {s_rms:g} rpm, max {s_max:g} rpm)" if math.isfinite(s_rms) else ""
    lines.append(
        f"model - experiment over {a['n_points']} points: RMS {a['rms_difference']:.1f} rpm, "
        f"max {a['max_abs_difference']:.1f} rpm" + study
    )
    lines.append(
        f"DEM runs: {a['n_simulations_new']} new, {a['n_simulations_cached']} from the cache, "
        f"{a['n_simulations_used']} used; noise {a['dem_noise_rpm']:.1f} rpm, tolerance "
        f"{a['tolerance_rpm']:.1f} rpm; simulation wall time {a['simulation_wall_s']:.1f} s"
    )
    lines += fidelity_notes(ds)
    moved = float(a.get("verify_moved_rpm", math.nan))
    if math.isfinite(moved):
        conv = (
            "converged"
            if moved <= float(a["tolerance_rpm"])
            else "NOT converged: the answer is the best verified one"
        )
        n_off = int(a.get("n_unverified", 0))
        done = (
            "every point with sand was run at the reported parameters"
            if n_off == 0
            else f"{n_off} points with sand were not run at them (--max-runs stopped the "
            "round, or before it their closest run looked the same, both stalled, and the "
            "refit no longer says so)"
        )
        lines.append(
            f"verified: {done}; refitted on the verification runs, the surrogate would "
            f"still move a point by {moved:.1f} rpm ({conv})"
        )
        chi2 = json.loads(a.get("verify_chi2", "[]"))
        k = int(a.get("verify_round", 0))
        back = json.loads(a.get("verify_backtracks", "[]"))
        sets = json.loads(a.get("verify_stage_sets", "{}"))
        if (len(chi2) > 1 or sets) and 0 < k <= len(chi2):
            how = ""
            if back:
                step = json.loads(a.get("settings", "{}")).get("backtrack_step", 0.5)
                how = (
                    f"; backtracked ({_fraction(step)} of the way from the best round to the "
                    "worse one): " + ", ".join(f"round {b}" for b in back)
                )
            stages = json.loads(a.get("verify_stage_rounds", "{}"))
            if len(set(stages.values())) > 1 or sets:
                lines.append(_combined(a, stages, chi2, how))
            else:
                lines.append(
                    f"the answer is verification round {k} of {len(chi2)}, whose runs fit best "
                    "(chi-square of each round's runs, with the bulk-density priors: "
                    + ", ".join(f"{c:.1f}" for c in chi2)
                    + how
                    + ")"
                )
        reruns = json.loads(a.get("verify_set_reruns", "{}"))
        if reruns:
            lines.append(
                "rerun at the current drive (a complete set of the search's own runs fitted "
                "the stage better than every round so far, at a drive too far away to combine): "
                + ", ".join(
                    f"the {m} % bed in round " + ", ".join(str(r) for r in rs)
                    for m, rs in sorted(reruns.items(), key=lambda x: float(x[0]))
                )
            )
        if "model_beds" in ds:
            beds = ds["model_beds"].values
            multi = beds[np.isfinite(beds) & (beds > 1)]
            if multi.size:
                lines.append(
                    f"{multi.size} points in contact are the mean over {int(multi.max())} "
                    "bed seeds (the bed-to-bed scatter is largest there)"
                )
    bound = json.loads(a.get("at_search_bound", "[]"))
    if bound:
        lines.append("at the search bound (no standard error): " + ", ".join(bound))
    for f in json.loads(a.get("failed_runs", "[]")):
        prm = f["params"]
        lines.append(
            f"failed run: mass {prm['mass']:g} kg, CED {prm['ced']:g}, period {prm['period']:g} s, "
            f"T_stall {prm['t_stall']:g} N m, dt_scale {prm['dt_scale']:g}: {f['reason']}"
            + (" (retried with dt_scale 0.5)" if f["retried"] else "")
        )
    return "\n".join(lines)


def _combined(a, stages: dict, chi2: list, how: str) -> str:
    """The summary's line for an answer that combines verification rounds per
    moisture (``calibration.combine``)."""
    per = json.loads(a.get("verify_stage_chi2", "[]"))
    sets = json.loads(a.get("verify_stage_sets", "{}"))
    got = sum(sets[m]["chi2"] if m in sets else per[r - 1][m] for m, r in stages.items())
    return (
        "the answer combines the verification rounds per moisture, each stage's CED and "
        "bulk density from the round whose runs fit it best, or from a complete set of the "
        "search's own runs of that stage that fits it clearly better ("
        + ", ".join(
            f"{m} % from the runs of {sets[m]['runs']}" if m in sets else f"{m} % from round {r}"
            for m, r in stages.items()
        )
        + f"; the drive from round {stages[min(stages, key=float)]}, the rounds' drives "
        f"agreeing within {float(a.get('verify_combine_drift_rpm', 0.0)):.1f} rpm): "
        f"chi-square {got:.1f} ("
        + ("round 1 alone: " if len(chi2) == 1 else f"each of the {len(chi2)} rounds alone: ")
        + ", ".join(f"{c:.1f}" for c in chi2)
        + how
        + ")"
    )


def _fraction(step: float) -> str:
    """A step of a backtrack in words ("half" for 0.5)."""
    return {0.5: "half", 0.25: "a quarter"}.get(step, f"{step:g}")
