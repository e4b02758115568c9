"""How well can the study's points identify a CED at all? The model's rpm
against CED at each moist point, and the smallest CED error it allows.

    .venv/bin/python benchmarks/bench_ced_sensitivity.py --preset fast --moisture 2 \\
        --ced 0,12000,24000 --workers 2 --json ced_sensitivity.json

At the study's points of one moisture (its masses in
``sandcal.calibrate.STUDY_SELECTION``, at 300 / 400 / 500 kPa on the drive of
the self-consistency check's truth, ``bench_self_consistency.study_truth``;
the bulk density of ``labdata/bulk_density.csv``) the same bed (``--seed``)
runs at each CED of ``--ced``. Printed per point: the rpm at each CED ± its
run error and the slope d rpm / d CED over the CED range's two ends. Then
the Cramér-Rao bound of a fit of the CED alone (every other parameter given,
the bulk density too) from these points, each with the noise sigma:

    se(CED) >= sigma / sqrt(sum_i slope_i^2)

for sigma = the preset's bed-to-bed floor (``BED_SCATTER_RPM``, 8.2 rpm with
``fast``; 16.8 when this was first measured), that floor over sqrt(N) for N
beds per point, and 8.1 rpm (the floor measured before the contact fix).
Relative to the middle CED of
``--ced`` (the truth of the self-consistency check at 2 % is 12,000 J/m^3),
this is the smallest relative standard error any search can reach with those
points, against issue 9's goal of 25 %. The bound is linear: where the
response jumps (a stall at one CED and not at the next) the slope over the
range overstates what a fit near the truth sees.

``--drive-from processed/calibration.nc --bulk-density 1045`` runs the same
at a calibration's drive and bulk density instead (the probe that
``docs/calibration.md``, "Where the model misses", asks for).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from bench_self_consistency import POINTS, study_truth  # the sibling script (benchmarks/)

from sandcal.calibrate import STUDY_SELECTION
from sandcal.calibrate.settings import BED_SCATTER_RPM
from sandcal.dem import Simulator
from sandcal.seam import SimParams


def bound(slopes: list[float], sigma: float) -> float:
    """Cramér-Rao bound on the error of one parameter fitted to points with
    these slopes, each with noise *sigma*: ``sigma / sqrt(sum slope^2)``."""
    info = sum(s * s for s in slopes)
    return sigma / math.sqrt(info) if info > 0 else math.inf


def _with_drive(truth, path):
    """*truth* with the drive (period, stall torque per point) of the
    calibration result at *path*."""
    from dataclasses import replace

    import xarray as xr

    with xr.open_dataset(path) as ds:
        period = {float(p): float(ds.period.sel(point=p)) for p in POINTS}
        t_stall = {float(p): float(ds.t_stall.sel(point=p)) for p in POINTS}
    return replace(truth, period=period, t_stall=t_stall)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--moisture", type=float, default=2.0)
    ap.add_argument("--ced", default="0,12000,24000", help="CEDs [J/m^3], increasing")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--bulk-density",
        type=float,
        default=None,
        help="bulk density [kg/m^3] of the beds (default: labdata/bulk_density.csv's)",
    )
    ap.add_argument(
        "--drive-from",
        default=None,
        metavar="CALIBRATION_NC",
        help="take the period and stall torque per point from a calibration result "
        "(processed/calibration.nc) instead of the self-consistency truth",
    )
    args = ap.parse_args()
    ceds = [float(c) for c in args.ced.split(",")]
    truth = study_truth({2.0: 12000.0, 4.0: 21000.0})
    if args.drive_from:
        truth = _with_drive(truth, args.drive_from)
    rho = args.bulk_density or truth.bulk_density[args.moisture]
    masses = [m for m in STUDY_SELECTION[args.moisture] if m > 0]
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_ced_"))
    sim = Simulator(args.preset, workdir=work / args.preset, mpi_ranks=1)
    jobs = [
        (m, p, c, SimParams(m, c, truth.period[p], truth.t_stall[p], args.seed, bulk_density=rho))
        for m in masses
        for p in POINTS
        for c in ceds
    ]
    for m in masses:  # fill each bed once before the runs race for it
        for c in ceds:
            sim.ensure_bed(SimParams(m, c, 0.2, 1.0, args.seed, bulk_density=rho))

    def one(job):
        m, p, c, params = job
        res = sim(params)
        print(
            f"  {m:5g} kg {p:4g} kPa CED {c:7g}: {res.rpm:6.1f} ± {res.rpm_se:4.1f} rpm "
            f"{res.status} {res.reason}",
            flush=True,
        )
        return {
            "mass": m,
            "point": p,
            "ced": c,
            "rpm": res.rpm,
            "rpm_se": res.rpm_se,
            "status": res.status,
            "lammps_wall_s": res.extra.get("lammps_wall_s"),
        }

    with ThreadPoolExecutor(args.workers) as ex:
        rows = list(ex.map(one, jobs))
    print(
        f"\n{args.preset}, {args.moisture:g} %, bulk density {rho:g} kg/m^3, bed seed {args.seed}"
    )
    slopes = []
    for m in masses:
        for p in POINTS:
            rs = [r for r in rows if r["mass"] == m and r["point"] == p]
            s = (rs[-1]["rpm"] - rs[0]["rpm"]) / (ceds[-1] - ceds[0])
            slopes.append(s)
            line = "  ".join(f"{r['rpm']:6.1f}" for r in rs)
            print(
                f"{m:5g} kg {p:4g} kPa: rpm at CED {args.ced}: {line}  "
                f"slope {1e3 * s:+.2f} rpm per 1000 J/m^3"
            )
    mid = ceds[len(ceds) // 2]
    floor = BED_SCATTER_RPM.get(args.preset, 0.0)
    out = {"preset": args.preset, "moisture": args.moisture, "ceds": ceds, "runs": rows}
    out["bounds"] = {}
    for label, sigma in [
        (f"floor {floor}", floor),
        *[(f"floor/sqrt({n})", floor / math.sqrt(n)) for n in (2, 5)],
        ("8.1", 8.1),
    ]:
        se = bound(slopes, sigma)
        out["bounds"][label] = se
        print(
            f"sigma {sigma:5.2f} rpm ({label}): se(CED) >= {se:,.0f} J/m^3 "
            f"= {100 * se / mid:.0f} % of {mid:g} (goal <= 25 %)"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
