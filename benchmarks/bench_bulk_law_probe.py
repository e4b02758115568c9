"""Run one moisture's points with a bed density that depends on the mass, at a
finished calibration's drive: does the mass law that
``bench_bulk_per_mass.py`` infers from the run caches do what it promises?

    python benchmarks/bench_bulk_law_probe.py PROCESSED --moisture 2 \
        --rho10 1108 --kappa 0.31 [--ced 0] [--seeds 1,2] [--workers 1] [--json out.json]

Every mass of the moisture's points with sand is run at every pressure point
of ``PROCESSED/calibration.nc`` (``--calibration`` for another file), at that
point's calibrated drive (period, stall torque), with the CED given and the
bulk density ``rho_10 (m / 10 kg)^kappa`` rounded to the calibration's 5
kg/m³ step (``surrogate.BULK_STEP``), on each bed seed. The runs go through
the run cache of ``PROCESSED/cache/runs`` like a calibration's (a finished
run is never made again). It prints model against lab per point, the mean
over the seeds, and the stage's RMS and chi-square with the calibration's
DEM noise per bed (``dem_noise_rpm``) divided by the number of beds, beside
the same figures of the calibration's own table at that moisture.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def law(rho10: float, kappa: float, mass: float, step: float) -> float:
    """``rho_10 (m / 10 kg)^kappa`` rounded to *step* [kg/m^3]."""
    return step * round(rho10 * (mass / 10.0) ** kappa / step)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("processed", type=Path)
    ap.add_argument("--calibration", type=Path)
    ap.add_argument("--moisture", type=float, required=True)
    ap.add_argument("--rho10", type=float, required=True, help="bulk density at 10 kg [kg/m^3]")
    ap.add_argument("--kappa", type=float, required=True, help="exponent of the mass law [1]")
    ap.add_argument("--ced", type=float, default=0.0, help="CED [J/m^3]")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)

    import xarray as xr

    from sandcal import pipeline
    from sandcal.calibrate.runner import RunCache, Runner, make_params
    from sandcal.calibrate.surrogate import BULK_STEP

    ds = xr.load_dataset(a.calibration or a.processed / "calibration.nc")
    preset = json.loads(ds.attrs["simulator_identity"]).get("preset", "fast")
    sim = pipeline.simulator("dem", a.processed, preset=preset)
    runner = Runner(
        sim, RunCache(a.processed / "cache" / "runs"), workers=a.workers, max_runs=10**6
    )
    seeds = [int(s) for s in a.seeds.split(",")]
    x = a.moisture
    masses = [
        float(m)
        for m in ds.mass.values
        if m > 0 and np.isfinite(ds.experiment_rpm.sel(moisture=x, mass=m)).any()
    ]
    reqs = []
    for m in masses:
        rho = law(a.rho10, a.kappa, m, BULK_STEP)
        for k, p in enumerate(ds.point.values):
            per, ts = float(ds.period[k]), float(ds.t_stall[k])
            for s in seeds:
                prm = make_params(m, a.ced, per, ts, seed=s, bulk_density=rho)
                reqs.append((prm, {(x, m, float(p))}, "bulk law probe"))
    recs = runner.run(reqs, desc=f"{x:g} % with the mass law")
    by_point: dict = {}
    for rec in recs:
        (_, m, p) = next(iter(rec.tags))
        by_point.setdefault((m, p), []).append(rec)
    noise = float(ds.attrs.get("dem_noise_rpm", 8.2))
    rows, z2, d_law, d_cal, z2_cal = [], [], [], [], []
    print(
        f"# {x:g} %, CED {a.ced:g} J/m^3, bulk density {a.rho10:g} (m/10 kg)^{a.kappa:g}; "
        f"seeds {a.seeds}; DEM noise {noise:.1f} rpm per bed"
    )
    print(" mass  point  bulk   model rpm (beds)            lab rpm        law - lab   table - lab")
    for (m, p), rs in sorted(by_point.items()):
        sel = dict(moisture=x, mass=m, point=p)
        lab, lab_se = float(ds.experiment_rpm.sel(**sel)), float(ds.experiment_rpm_se.sel(**sel))
        table = float(ds.model_rpm.sel(**sel))
        beds = [float(r.result.rpm) for r in rs if r.ok]
        if not beds:
            continue
        mean = float(np.mean(beds))
        var = lab_se**2 + noise**2 / len(beds)
        z2.append((mean - lab) ** 2 / var)
        d_law.append(mean - lab)
        d_cal.append(table - lab)
        nb = int(ds.model_beds.sel(**sel)) if "model_beds" in ds else 1
        z2_cal.append((table - lab) ** 2 / (lab_se**2 + noise**2 / max(nb, 1)))
        rows.append(
            {"mass": m, "point": p, "bulk_density": float(rs[0].params.bulk_density)}
            | {"rpm_beds": beds, "rpm": mean, "lab": lab, "lab_se": lab_se, "table": table}
            | {"new_runs": sum(not r.cached for r in rs)}
        )
        shown = ", ".join(f"{b:.1f}" for b in beds)
        print(
            f"{m:5.1f} {p:6.0f} {rs[0].params.bulk_density:5.0f}   {mean:6.1f} ({shown})"
            f"{'':>{max(1, 18 - 7 * len(beds))}} {lab:6.1f} ± {lab_se:4.1f}   "
            f"{mean - lab:+7.1f}   {table - lab:+7.1f}"
        )
    n = len(d_law)
    rms = lambda d: float(np.sqrt(np.mean(np.square(d))))  # noqa: E731
    out = {
        "moisture": x,
        "rho10": a.rho10,
        "kappa": a.kappa,
        "ced": a.ced,
        "seeds": seeds,
        "rms_law": rms(d_law),
        "max_law": float(np.max(np.abs(d_law))),
        "chi2_sum_law": float(np.sum(z2)),
        "rms_table": rms(d_cal),
        "max_table": float(np.max(np.abs(d_cal))),
        "chi2_sum_table": float(np.sum(z2_cal)),
        "n_points": n,
        "new_runs": sum(r["new_runs"] for r in rows),
        "rows": rows,
    }
    print(
        f"mass law: RMS {out['rms_law']:.1f} / max {out['max_law']:.1f} rpm, "
        f"chi-square {out['chi2_sum_law']:.1f} over {n} points; the calibration's table "
        f"at {x:g} %: RMS {out['rms_table']:.1f} / max {out['max_table']:.1f}, "
        f"chi-square {out['chi2_sum_table']:.1f}; {out['new_runs']} new runs"
    )
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
