"""Verify a calibration: run the model at its final parameters at every target
point, and compare with the model values its table reports.

    python benchmarks/bench_verify.py --processed processed --workers 2 --out verify.json

The table of ``calibration.nc`` holds, at each point, the run *closest* to the
final parameters by the surrogate: a point is run again only when the
surrogate says the parameters moved it by more than the tolerance
(``tolerance_rpm``, 2.77 DEM-noise standard errors). Where the model's response
jumps (a paddle that stalls), the surrogate's drift is wrong, and the table is
not the model at its parameters. This benchmark runs every point with sand at
exactly the final parameters (through the run cache, so a run made before
costs nothing) and prints, per point, the table's value, its drift, the
verified value and the experiment; then the RMS and max of model - experiment
over the table's points with the table's values and with the verified ones
(the no-sand points are exact by construction and kept).

``--cached-only`` verifies only the points whose run at the final parameters
the cache already holds, with no new run: the figure of a verification round
cut short, over those points.

``--model-config FILE`` runs the same parameters under other DEM model settings
(a TOML over the preset's, as ``sandcal calibrate --model-config`` takes), e.g.
another rolling friction: how a contact-model change moves every point before
any recalibration (``contact_campaign.md``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np


def run_bulk(ds, moisture: float) -> float:
    """The bulk density [kg/m^3] of the calibration's runs at *moisture*: a
    calibrated one rounded to ``BULK_STEP`` as ``Theta.params`` rounds it."""
    from sandcal.calibrate.search import BULK_STEP

    s = ds.sel(moisture=moisture)
    bulk = float(s.bulk_density)
    if "bulk_density_calibrated" in s and int(s.bulk_density_calibrated):
        bulk = BULK_STEP * round(bulk / BULK_STEP)
    return bulk


def requests(ds):
    """``(params, {(moisture, mass, point)}, "verify final")`` for every point
    with sand and an experiment, at the calibration's final parameters (and
    with its contact law per moisture, ``--sand-contact``)."""
    from sandcal.calibrate.runner import make_params
    from sandcal.calibrate.settings import calibration_sand

    seed = int(json.loads(ds.attrs["settings"]).get("seed", 1))
    contact = calibration_sand(ds)
    out = []
    for mo in ds.moisture.values:
        s = ds.sel(moisture=mo)
        bulk = run_bulk(ds, mo)
        for m in ds.mass.values:
            for p in ds.point.values:
                if m <= 0 or not np.isfinite(
                    float(ds.experiment_rpm.sel(moisture=mo, mass=m, point=p))
                ):
                    continue
                params = make_params(
                    float(m),
                    float(s.ced),
                    float(ds.period.sel(point=p)),
                    float(ds.t_stall.sel(point=p)),
                    seed,
                    bulk_density=bulk,
                    sand=contact.get(float(mo), ()),
                )
                out.append((params, {(float(mo), float(m), float(p))}, "verify final"))
    return out


def cached(reqs, ident: dict, cache) -> list:
    """The requests of *reqs* whose run the run cache *cache* holds for a
    simulator of identity *ident*."""
    from sandcal.calibrate.runner import run_key

    return [r for r in reqs if run_key(r[0], ident) in cache]


def simulator(ds, processed: Path, model_config: Path | None = None):
    """The calibration's own simulator (its preset), with the settings of
    *model_config* over the preset's when given: the same parameters under
    another contact model, in their own run-cache entries."""
    from sandcal import pipeline

    preset = json.loads(ds.attrs["simulator_identity"]).get("preset", "fast")
    return pipeline.simulator("dem", processed, preset=preset, model_config_file=model_config)


def run(
    processed: Path,
    workers: int = 1,
    calibration: Path | None = None,
    model_config: Path | None = None,
    cached_only: bool = False,
) -> dict:
    """The verification: every point with sand run at the final parameters.
    With *cached_only*, only the points whose run the cache holds (no new run);
    the figures are then over those points (and the no-sand ones) alone."""
    import xarray as xr

    from sandcal.calibrate.runner import RunCache, Runner

    ds = xr.load_dataset(calibration or processed / "calibration.nc")
    sim = simulator(ds, processed, model_config)
    preset = sim.preset
    cache = RunCache(processed / "cache" / "runs")
    runner = Runner(sim, cache, workers=workers, max_runs=10**6)
    reqs = cached(requests(ds), sim.identity(), cache) if cached_only else requests(ds)
    rows = []
    for rec in runner.run(reqs, desc="verify at the final parameters"):
        (mo, m, p) = sorted(rec.tags)[0]
        sel = dict(moisture=mo, mass=m, point=p)
        rows.append(
            {
                "moisture": mo,
                "mass_kg": m,
                "point_kPa": p,
                "table_rpm": float(ds.model_rpm.sel(**sel)),
                "table_drift_rpm": float(ds.model_drift.sel(**sel)),
                "verified_rpm": float(rec.result.rpm) if rec.ok else math.nan,
                "verified_rpm_se": float(rec.result.rpm_se) if rec.ok else math.nan,
                "experiment_rpm": float(ds.experiment_rpm.sel(**sel)),
                "new_run": not rec.cached,
            }
        )
    diff_t = ds.difference.values
    keep = np.isfinite(diff_t)
    diff_v = diff_t.copy()
    if cached_only:  # the points with sand not verified are left out of both figures
        diff_v[:, ds.mass.values > 0, :] = np.nan
    for r in rows:
        i = int(np.where(ds.moisture.values == r["moisture"])[0][0])
        j = int(np.where(ds.mass.values == r["mass_kg"])[0][0])
        k = int(np.where(ds.point.values == r["point_kPa"])[0][0])
        diff_v[i, j, k] = r["verified_rpm"] - r["experiment_rpm"]

    def fig(d):
        v = d[keep & np.isfinite(d)]
        return float(np.sqrt(np.mean(v**2))), float(np.max(np.abs(v))), int(v.size)

    return {
        "preset": preset,
        "points": rows,
        "table": fig(np.where(np.isfinite(diff_v), diff_t, np.nan) if cached_only else diff_t),
        "verified": fig(diff_v),
        "cached_only": bool(cached_only),
        "new_runs": int(runner.n_new),
        "simulation_wall_s": float(runner.wall_s),
    }


def dry(processed: Path, calibration: Path | None, model_config: Path | None = None) -> int:
    """Print which verification runs are in the cache already."""
    import xarray as xr

    from sandcal.calibrate.runner import RunCache

    ds = xr.load_dataset(calibration or processed / "calibration.nc")
    ident = simulator(ds, processed, model_config).identity()
    reqs = requests(ds)
    hits = [sorted(t)[0] for _, t, _ in cached(reqs, ident, RunCache(processed / "cache" / "runs"))]
    print(f"{len(hits)} of {len(reqs)} verification runs cached: {hits}")
    return 0


def show(res: dict) -> str:
    lines = [
        f"{'moist':>5} {'mass':>5} {'kPa':>4} {'table':>8} {'drift':>6} {'verified':>14}"
        f" {'lab':>7} {'table-lab':>9} {'verif-lab':>9}"
    ]
    for r in res["points"]:
        lines.append(
            f"{r['moisture']:5g} {r['mass_kg']:5g} {r['point_kPa']:4.0f} {r['table_rpm']:8.1f}"
            f" {r['table_drift_rpm']:6.1f} {r['verified_rpm']:8.1f} ± {r['verified_rpm_se']:<4.1f}"
            f" {r['experiment_rpm']:7.1f} {r['table_rpm'] - r['experiment_rpm']:+9.1f}"
            f" {r['verified_rpm'] - r['experiment_rpm']:+9.1f}"
        )
    for name in ("table", "verified"):
        rms, mx, n = res[name]
        lines.append(
            f"model - experiment, {name:8}: RMS {rms:6.1f} rpm, max {mx:6.1f} rpm, {n} points"
        )
    if res.get("cached_only"):
        lines.append("(--cached-only: both figures over the verified points and the no-sand ones)")
    lines.append(
        f"{res['new_runs']} new runs ({res['preset']}), simulation wall time "
        f"{res['simulation_wall_s'] / 60:.1f} min"
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--processed", default="processed", type=Path)
    ap.add_argument(
        "--calibration", default=None, type=Path, help="default PROCESSED/calibration.nc"
    )
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument(
        "--model-config",
        default=None,
        type=Path,
        help="TOML of DEM model settings over the preset's (as sandcal calibrate's): "
        "the calibration's parameters under another contact model",
    )
    ap.add_argument("--out", default=None, type=Path)
    ap.add_argument("--dry-run", action="store_true", help="only say which runs are cached")
    ap.add_argument(
        "--cached-only",
        action="store_true",
        help="verify only the points whose run at the final parameters the cache holds "
        "(no new run), e.g. of a verification round cut short; the figures cover those points",
    )
    args = ap.parse_args(argv)
    if args.dry_run:
        return dry(args.processed, args.calibration, args.model_config)
    res = run(args.processed, args.workers, args.calibration, args.model_config, args.cached_only)
    print(show(res))
    if args.out:
        args.out.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
