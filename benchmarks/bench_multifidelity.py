"""The multi-fidelity `r3mm` calibration, read back: its figures and the
`fast` / `r3mm` pairs it ran at the same parameters.

    # the calibration itself (hours; in the background):
    sandcal calibrate --preset r3mm --coarse-preset fast --workers 2
    # then:
    python benchmarks/bench_multifidelity.py --processed processed --out mf.json

Printed, from ``calibration.nc`` (the multi-fidelity result) and
``calibration_fast.nc`` (its coarse half) in ``--processed``, and the run
cache beside them:

* the parameters with their standard errors, `fast` and corrected side by side;
* the RMS and max of model - experiment over the 36 points, for the `fast`
  calibration, for the multi-fidelity one, and over the points of the latter
  that are fine runs only (the others are the corrected surrogate's values);
* per fine run: the `fast` run at the same parameters (where the coarse
  calibration has one), both steady rpm and sand torques, their difference,
  the fine/coarse torque factor, and the run's wall time from the cache;
* the run counts and wall times (coarse, fine, total).

Issue 10 asks for an `r3mm` calibration within 3 h on 2 cores; issue 9 for
`fast` and `r3mm` within 15 rpm (or 2 DEM-noise se) at the same drive.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np


def _cache_entry(processed: Path, key: str) -> dict:
    path = processed / "cache" / "runs" / f"{key}.json"
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, ValueError):
        return {}


def _params(ds, i) -> tuple:
    return tuple(
        round(float(ds[f"sim_{n}"].values[i]), 9)
        for n in ("mass", "ced", "period", "t_stall", "bulk_density", "seed")
    )


def _fit(ds, points_only=None) -> tuple[float, float, int]:
    d = ds["difference"].values
    keep = np.isfinite(d)
    if points_only is not None:
        keep &= points_only
    v = d[keep]
    return float(np.sqrt(np.mean(v**2))), float(np.max(np.abs(v))), int(keep.sum())


def pairs(fine, coarse, processed: Path) -> list[dict]:
    """Each point with a fine run beside the `fast` run the coarse calibration
    used there: ``same_parameters`` when that run had the fine run's parameters
    exactly, else the coarse table's drift says how far its parameters were."""
    index = {str(k): i for i, k in enumerate(fine.sim_key.values)}
    c_index = {str(k): i for i, k in enumerate(coarse.sim_key.values)}
    rows = []
    for mo in fine.moisture.values:
        for m in fine.mass.values:
            for p in fine.point.values:
                key = str(fine.model_sim_key.sel(moisture=mo, mass=m, point=p).values)
                if key not in index or m <= 0:
                    continue
                i = index[key]
                entry = _cache_entry(processed, key)
                row = {
                    "moisture": float(mo),
                    "mass_kg": float(m),
                    "point_kPa": float(p),
                    "ced": float(fine.sim_ced.values[i]),
                    "bulk_density": float(fine.sim_bulk_density.values[i]),
                    "period_s": float(fine.sim_period.values[i]),
                    "r3mm_rpm": float(fine.sim_rpm.values[i]),
                    "r3mm_rpm_se": float(fine.sim_rpm_se.values[i]),
                    "r3mm_sand_torque": float(fine.sim_sand_torque.values[i]),
                    "r3mm_steady": bool(fine.sim_steady.values[i]),
                    "r3mm_wall_s": float(entry.get("result", {}).get("wall_s") or math.nan),
                    "stage": str(fine.sim_stage.values[i]),
                    "experiment_rpm": float(fine.experiment_rpm.sel(moisture=mo, mass=m, point=p)),
                }
                sel = dict(moisture=mo, mass=m, point=p)
                ckey = str(coarse.model_sim_key.sel(**sel).values)
                if ckey in c_index:
                    j = c_index[ckey]
                    row |= {
                        "fast_rpm": float(coarse.model_rpm.sel(**sel)),
                        "fast_rpm_se": float(coarse.model_rpm_se.sel(**sel)),
                        "fast_sand_torque": float(coarse.sim_sand_torque.values[j]),
                        "fast_drift_rpm": float(coarse.model_drift.sel(**sel)),
                        "same_parameters": _params(coarse, j) == _params(fine, i),
                    }
                    row["difference_rpm"] = row["r3mm_rpm"] - row["fast_rpm"]
                rows.append(row)
    return rows


def first_round(fine, coarse) -> list[dict]:
    """The coarse-graining check: each fine run of the first round (at the
    `fast` answer) beside the `fast` run with the same parameters, where the
    coarse calibration has one (else the `fast` model value at that point and
    its drift)."""
    by_params = {_params(coarse, i): i for i in range(coarse.sizes["sim"])}
    rows = []
    for i in range(fine.sizes["sim"]):
        if not str(fine.sim_stage.values[i]).startswith("fine correction"):
            continue
        tags = [t for t in str(fine.sim_targets.values[i]).split(";") if t]
        mo, m, p = (float(x) for x in tags[0].split(":"))
        row = {
            "moisture": mo,
            "mass_kg": m,
            "point_kPa": p,
            "r3mm_rpm": float(fine.sim_rpm.values[i]),
            "r3mm_rpm_se": float(fine.sim_rpm_se.values[i]),
            "r3mm_sand_torque": float(fine.sim_sand_torque.values[i]),
        }
        j = by_params.get(_params(fine, i))
        if j is not None:
            row |= {
                "fast_rpm": float(coarse.sim_rpm.values[j]),
                "fast_rpm_se": float(coarse.sim_rpm_se.values[j]),
                "fast_sand_torque": float(coarse.sim_sand_torque.values[j]),
                "same_parameters": True,
            }
        else:
            sel = dict(moisture=mo, mass=m, point=p)
            row |= {
                "fast_rpm": float(coarse.model_rpm.sel(**sel)),
                "fast_rpm_se": float(coarse.model_rpm_se.sel(**sel)),
                "fast_sand_torque": math.nan,
                "same_parameters": False,
                "fast_drift_rpm": float(coarse.model_drift.sel(**sel)),
            }
        row["difference_rpm"] = row["r3mm_rpm"] - row["fast_rpm"]
        rows.append(row)
    return rows


def fast_twins(processed: Path, coarse: str = "fast", workers: int = 1) -> list[dict]:
    """Run the coarse model at exactly the parameters of the first fine round
    (through the run cache, so a twin run before costs nothing): the coarse
    search is traced again from the cache, and each correction point of
    :func:`sandcal.calibrate.multifidelity.correction_points` is run at its
    answer, as the multi-fidelity calibration runs the fine model there."""
    from sandcal import pipeline
    from sandcal.calibrate.calibration import search
    from sandcal.calibrate.multifidelity import correction_points
    from sandcal.calibrate.runner import Runner

    c_sim, _k, targets, settings = pipeline._calibration_inputs(
        processed, "dem", points=(300.0, 400.0, 500.0), moistures=None, preset=coarse
    )
    cache = processed / "cache" / "runs"
    st, _ = search(targets, c_sim, cache=cache, settings=settings, workers=workers)
    reqs = []
    for key in correction_points(st.problem):
        mo, m, p = key
        params = st.theta.params(mo, m, p, settings.seed, *settings.run_inputs(mo))
        reqs.append((params, {key}, "fast twin"))
    runner = Runner(c_sim, st.runner.cache, workers=workers)
    rows = []
    for rec in runner.run(reqs, desc="fast twins"):
        (mo, m, p) = sorted(rec.tags)[0]
        rows.append(
            {
                "moisture": mo,
                "mass_kg": m,
                "point_kPa": p,
                "key": rec.key,
                "params": rec.params.as_dict(),
                "fast_rpm": rec.result.rpm,
                "fast_rpm_se": rec.result.rpm_se,
                "fast_sand_torque": rec.result.sand_torque,
                "cached": rec.cached,
            }
        )
    return rows


def parameters(ds) -> dict:
    out = {}
    for p in ds.point.values:
        s = ds.sel(point=p)
        out[f"period {p:g} kPa [s]"] = (float(s.period), float(s.period_se))
        out[f"T_stall {p:g} kPa [N m]"] = (float(s.t_stall), float(s.t_stall_se))
    for m in ds.moisture.values:
        s = ds.sel(moisture=m)
        out[f"CED {m:g} % [J/m^3]"] = (float(s.ced), float(s.ced_se))
        out[f"bulk density {m:g} % [kg/m^3]"] = (
            float(s.bulk_density),
            float(s.bulk_density_se),
        )
    return out


def run(processed: Path) -> dict:
    import xarray as xr

    fine = xr.load_dataset(processed / "calibration.nc")
    coarse = xr.load_dataset(processed / "calibration_fast.nc")
    is_run = np.vectorize(lambda k: bool(k) and k != "surrogate")(
        fine["model_sim_key"].values.astype(str)
    )
    fa = fine.attrs
    return {
        "fidelity": fa.get("fidelity", ""),
        "parameters_fast": parameters(coarse),
        "parameters_r3mm": parameters(fine),
        "fit_fast": _fit(coarse),
        "fit_r3mm": _fit(fine),
        "fit_r3mm_runs_only": _fit(fine, is_run),
        "chi2_fast": json.loads(coarse.attrs["chi2_reduced"]),
        "chi2_r3mm": json.loads(fa["chi2_reduced"]),
        "at_search_bound": json.loads(fa["at_search_bound"]),
        "fine_log_ratio": json.loads(fa.get("fine_log_ratio", "{}")),
        "pairs": pairs(fine, coarse, processed),
        "first_round": first_round(fine, coarse),
        "runs_fast": int(coarse.attrs["n_simulations_used"]),
        "runs_r3mm": int(fine.attrs["n_simulations_used"]),
        "runs_r3mm_new": int(fine.attrs["n_simulations_new"]),
        "wall_fast_s": float(coarse.attrs["calibration_wall_s"]),
        "wall_total_s": float(fa["calibration_wall_s"]),
        "simulation_wall_r3mm_s": float(fa["simulation_wall_s"]),
        "dem_noise_r3mm_rpm": float(fa["dem_noise_rpm"]),
    }


def show(res: dict) -> str:
    lines = [res["fidelity"], "", f"{'parameter':30} {'fast':>22} {'r3mm (corrected)':>22}"]
    for k, (v, e) in res["parameters_r3mm"].items():
        cv, ce = res["parameters_fast"][k]
        lines.append(f"{k:30} {cv:>12.5g} ± {ce:<8.3g} {v:>12.5g} ± {e:<8.3g}")
    for name in ("fit_fast", "fit_r3mm", "fit_r3mm_runs_only"):
        rms, mx, n = res[name]
        lines.append(f"{name:20} RMS {rms:6.1f} rpm  max {mx:6.1f} rpm  over {n} points")
    lines.append(f"chi2 fast {res['chi2_fast']}  r3mm {res['chi2_r3mm']}")
    if res["at_search_bound"]:
        lines.append(f"at a search bound: {res['at_search_bound']}")
    lines.append("")
    lines.append(
        f"{'moist':>5} {'mass':>5} {'kPa':>4} {'CED':>7} {'bulk':>6} {'fast rpm':>14}"
        f" {'r3mm rpm':>14} {'diff':>7} {'T fast':>7} {'T r3mm':>7} {'lab':>6} {'wall':>6}"
        "  same params / stage"
    )
    for r in res["pairs"]:
        fast = f"{r['fast_rpm']:.1f} ± {r['fast_rpm_se']:.1f}" if "fast_rpm" in r else "-"
        diff = f"{r['difference_rpm']:+.1f}" if "difference_rpm" in r else "-"
        tf = f"{r['fast_sand_torque']:.3f}" if "fast_sand_torque" in r else "-"
        same = {True: "yes", False: f"no (drift {r.get('fast_drift_rpm', math.nan):.1f})"}
        lines.append(
            f"{r['moisture']:5g} {r['mass_kg']:5g} {r['point_kPa']:4.0f} {r['ced']:7.0f}"
            f" {r['bulk_density']:6.0f} {fast:>14} {r['r3mm_rpm']:>8.1f} ± {r['r3mm_rpm_se']:<4.1f}"
            f" {diff:>7} {tf:>7} {r['r3mm_sand_torque']:7.3f} {r['experiment_rpm']:6.1f}"
            f" {r['r3mm_wall_s'] / 60:5.1f}m  {same.get(r.get('same_parameters'), '-')}"
            f" / {r['stage']}"
        )
    lines.append("")
    lines.append("first round, at the fast answer (the coarse-graining check):")
    for r in res["first_round"]:
        same = (
            "same parameters"
            if r["same_parameters"]
            else (f"fast run drifted {r['fast_drift_rpm']:.1f} rpm from them")
        )
        lines.append(
            f"  {r['moisture']:g} % {r['mass_kg']:g} kg {r['point_kPa']:g} kPa: fast "
            f"{r['fast_rpm']:.1f} ± {r['fast_rpm_se']:.1f}, r3mm {r['r3mm_rpm']:.1f} ± "
            f"{r['r3mm_rpm_se']:.1f} rpm, difference {r['difference_rpm']:+.1f} ({same}); "
            f"sand torque fast {r['fast_sand_torque']:.3f}, r3mm {r['r3mm_sand_torque']:.3f} N m"
        )
    lines.append("")
    lines.append(
        f"runs: fast {res['runs_fast']}, r3mm {res['runs_r3mm']} ({res['runs_r3mm_new']} new); "
        f"DEM noise r3mm {res['dem_noise_r3mm_rpm']:.1f} rpm; wall: fast calibration "
        f"{res['wall_fast_s'] / 60:.1f} min, whole calibration {res['wall_total_s'] / 60:.1f} min"
        f" (r3mm simulations {res['simulation_wall_r3mm_s'] / 60:.1f} min)"
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--processed", default="processed", type=Path)
    ap.add_argument("--out", default=None, type=Path, help="write the figures as JSON")
    ap.add_argument(
        "--fast-twins",
        action="store_true",
        help="only run (or read from the cache) the fast model at the parameters of the "
        "first fine round, and print them; before or while the calibration runs",
    )
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args(argv)
    if args.fast_twins:
        rows = fast_twins(args.processed, workers=args.workers)
        for r in rows:
            print(
                f"{r['moisture']:g} % {r['mass_kg']:g} kg {r['point_kPa']:g} kPa: fast "
                f"{r['fast_rpm']:.1f} ± {r['fast_rpm_se']:.1f} rpm, sand torque "
                f"{r['fast_sand_torque']:.3f} N m {'(cached)' if r['cached'] else ''}"
            )
        if args.out:
            args.out.write_text(json.dumps(rows, indent=1, default=str))
        return 0
    res = run(args.processed)
    print(show(res))
    if args.out:
        args.out.write_text(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
