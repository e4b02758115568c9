"""Compare two contact models at a calibration's parameters, point by point.

    python benchmarks/contact_campaign.py VARIANT.json --runs BASE_RUNS.csv \
        [--calibration processed/calibration.nc] [--moist-only]

VARIANT.json is the output of ``bench_verify.py --model-config FILE --out``:
every point with sand run at the calibration's final parameters (bed seed 1)
under the variant's contact settings. The baseline is the same parameters
under the default settings, on the same bed seed: the runs are looked up in a
per-run CSV of an earlier calibration (``benchmarks/calibrations/*_runs_*.csv``,
columns mass_kg, ced_J_m3, bulk_density_kg_m3, period_s, t_stall_Nm, seed,
rpm), so no run is repeated. A point the baseline never ran (its surrogate
said it stalls) takes the calibration table's value.

It prints model - experiment per point for both, and the RMS and max per
moisture and over all points; with ``--moist-only`` also the mixed model that
keeps the baseline at 0 % and takes the variant at the moist contents (a
contact law per moisture). No recalibration: the drive, CEDs and bulk
densities are the calibration's, fitted under the default contact law.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from bench_verify import run_bulk  # the sibling script (benchmarks/): as its requests round it


def baseline_rpm(runs, ds, moisture: float, mass: float, point: float) -> tuple[float, str]:
    """Seed-1 rpm of the baseline run at the calibration's parameters of one
    point, or the table's value (``"table"``) when no such run exists."""
    s = ds.sel(moisture=moisture)
    bulk = run_bulk(ds, moisture)
    q = runs[
        (abs(runs.period_s - float(ds.period.sel(point=point))) < 1e-5)
        & (abs(runs.t_stall_Nm - float(ds.t_stall.sel(point=point))) < 1e-4)
        & (runs.mass_kg == mass)
        & (abs(runs.ced_J_m3 - float(s.ced)) < 1.0)
        & (abs(runs.bulk_density_kg_m3 - bulk) < 1.0)
        & (runs.seed == 1)
    ]
    if len(q):
        return float(q.rpm.iloc[-1]), "run"
    return float(ds.model_rpm.sel(moisture=moisture, mass=mass, point=point)), "table"


def figures(diffs: dict[float, list[float]]) -> dict:
    """RMS and max |d| per moisture and over all (key ``"all"``)."""
    out = {}
    every = []
    for mo, d in diffs.items():
        v = np.asarray([x for x in d if math.isfinite(x)])
        every.extend(v)
        out[mo] = (float(np.sqrt(np.mean(v**2))), float(np.max(np.abs(v))), int(v.size))
    v = np.asarray(every)
    out["all"] = (float(np.sqrt(np.mean(v**2))), float(np.max(np.abs(v))), int(v.size))
    return out


def compare(variant: dict, runs, ds) -> dict:
    """Per point: experiment, baseline and variant rpm; figures of each model
    over the calibration's points: those with sand, and the no-sand ones with
    the calibration's own difference (the same in every model; no contact)."""
    rows = []
    for r in variant["points"]:
        base, src = baseline_rpm(runs, ds, r["moisture"], r["mass_kg"], r["point_kPa"])
        rows.append(r | {"baseline_rpm": base, "baseline_source": src})
    base = {}
    var = {}
    mixed = {}
    for mo in ds.moisture.values:
        for p in ds.point.values:
            d = float(ds.difference.sel(moisture=mo, mass=0.0, point=p))
            if math.isfinite(d):
                for acc in (base, var, mixed):
                    acc.setdefault(float(mo), []).append(d)
    for r in rows:
        e = r["experiment_rpm"]
        mo = r["moisture"]
        base.setdefault(mo, []).append(r["baseline_rpm"] - e)
        var.setdefault(mo, []).append(r["verified_rpm"] - e)
        pick = r["baseline_rpm"] if mo == 0 else r["verified_rpm"]
        mixed.setdefault(mo, []).append(pick - e)
    return {
        "points": rows,
        "baseline": figures(base),
        "variant": figures(var),
        "moist_only": figures(mixed),
    }


def show(res: dict, moist_only: bool) -> str:
    lines = [
        f"{'moist':>5} {'mass':>5} {'kPa':>4} {'lab':>7} {'baseline':>9} {'variant':>14}"
        f" {'base-lab':>9} {'var-lab':>8}"
    ]
    for r in res["points"]:
        mark = "*" if r["baseline_source"] == "table" else " "
        lines.append(
            f"{r['moisture']:5g} {r['mass_kg']:5g} {r['point_kPa']:4.0f} {r['experiment_rpm']:7.1f}"
            f" {r['baseline_rpm']:8.1f}{mark} {r['verified_rpm']:8.1f}"
            f" ± {r['verified_rpm_se']:<4.1f}"
            f" {r['baseline_rpm'] - r['experiment_rpm']:+9.1f}"
            f" {r['verified_rpm'] - r['experiment_rpm']:+8.1f}"
        )
    lines.append("* the baseline never ran this point (its surrogate said it stalls): table value")
    names = ["baseline", "variant"] + (["moist_only"] if moist_only else [])
    for name in names:
        f = res[name]
        per = ", ".join(f"{mo:g} %: {f[mo][0]:.1f} / {f[mo][1]:.1f}" for mo in f if mo != "all")
        lines.append(
            f"{name:10}: RMS / max over {f['all'][2]} points "
            f"{f['all'][0]:.1f} / {f['all'][1]:.1f} rpm ({per})"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    import pandas as pd
    import xarray as xr

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variant", type=Path, help="bench_verify.py --out JSON of the variant")
    ap.add_argument("--runs", type=Path, required=True, help="per-run CSV of the baseline")
    ap.add_argument("--calibration", type=Path, default=Path("processed/calibration.nc"))
    ap.add_argument("--moist-only", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    ds = xr.load_dataset(args.calibration)
    runs = pd.read_csv(args.runs, comment="#")
    res = compare(json.loads(args.variant.read_text()), runs, ds)
    print(show(res, args.moist_only))
    if args.out:
        args.out.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
