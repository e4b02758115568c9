"""Precision on demand (``steady.se_target``) against today's stop, side by side.

    .venv/bin/python benchmarks/bench_precision.py --preset fast --target 4.2 \\
        --points 0:10,2:7.5,4:10 --drive 0.18993,2.225 --workers 2 --json precision.json

At each point (``moisture:mass``; the CED of the study's Table 8, the bulk
density of ``labdata/bulk_density.csv``) the same bed runs twice on the same
drive: once with today's rule (stop when steady) and once with
``steady.se_target = --target`` (go on after it is steady until
``se_inflation`` times the rpm's batch-means error is at most the target, or
to ``t_max``). ``--target 4.2`` is what ``sandcal calibrate --precision 0.25``
asks of a ``fast`` run on the bundled campaign: 0.25 sqrt(1.8^2 + 16.8^2), the
smallest lab error and the bed-to-bed floor. Prints per point both runs'
steady rpm ± their own error, the error from the measured autocorrelation
time, the simulated time, the wall time, whether the target was met, and the
difference of the two rpm in standard errors (issue 10: the answer must agree
within 2); then the totals of simulated and wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from _settings import drive  # benchmarks/
from bench_fidelity import STUDY_CED, pairs  # the sibling script (benchmarks/)

from sandcal.dem import Simulator
from sandcal.io.labdata import read_bulk_density
from sandcal.seam import SimParams


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--target", type=float, default=4.2, help="steady.se_target [rpm]")
    ap.add_argument("--points", default="0:10,2:7.5,4:10", help="moisture:mass,...")
    ap.add_argument("--drive", default="0.18993,2.225", help="period [s],T_stall [N m]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_precision_"))
    period, t_stall = drive(args.drive)
    bulk = read_bulk_density("labdata/bulk_density.csv")
    beds = work / "beds"  # one bed per point, shared by both rules
    sims = {
        "today": Simulator(args.preset, workdir=work / "today", bed_cache=beds),
        "precise": Simulator(
            args.preset,
            config={"steady": {"se_target": args.target}},
            workdir=work / "precise",
            bed_cache=beds,
        ),
    }
    points = pairs(args.points)
    params = [
        SimParams(m, STUDY_CED[mo], period, t_stall, seed=args.seed, bulk_density=bulk[mo])
        for mo, m in points
    ]
    for p in params:  # fill each bed once, before the two rules race for it
        sims["today"].ensure_bed(p)

    def one(job):
        name, p = job
        res = sims[name](p)
        return {
            "rule": name,
            "mass": p.mass,
            "ced": p.ced,
            "bulk_density": p.bulk_density,
            "status": res.status,
            "steady": bool(res.steady),
            "precise": res.extra.get("precise"),
            "rpm": res.rpm,
            "rpm_se": res.rpm_se,
            "rpm_se_tau": res.extra.get("rpm_se_tau"),
            "t_end": res.extra.get("t_end"),
            "lammps_wall_s": res.extra.get("lammps_wall_s"),
            "reason": res.reason,
        }

    jobs = [(name, p) for p in params for name in sims]
    with ThreadPoolExecutor(args.workers) as ex:
        rows = list(ex.map(one, jobs))
    print(f"{args.preset}, drive {period} s / {t_stall} N m, target {args.target} rpm")
    totals = {name: [0.0, 0.0] for name in sims}
    for (mo, m), i in zip(points, range(0, len(rows), 2), strict=True):
        a, b = rows[i], rows[i + 1]
        for r in (a, b):
            totals[r["rule"]][0] += r["t_end"] or 0.0
            totals[r["rule"]][1] += r["lammps_wall_s"] or 0.0
        z = (b["rpm"] - a["rpm"]) / math.hypot(a["rpm_se"], b["rpm_se"])
        print(
            f"{mo:3g} % {m:5g} kg:  "
            + "  ".join(
                f"{r['rule']} {r['rpm']:6.1f} ± {r['rpm_se']:4.1f} (tau {r['rpm_se_tau']:4.1f}) "
                f"rpm, {r['t_end']:.2f} s, {r['lammps_wall_s']:.0f} s wall, "
                f"precise {r['precise']}"
                for r in (a, b)
            )
            + f"  diff {b['rpm'] - a['rpm']:+.1f} rpm = {z:+.2f} se",
            flush=True,
        )
    for name, (t, w) in totals.items():
        print(f"total {name}: {t:.2f} s simulated, {w:.0f} s of LAMMPS wall time")
    if args.json:
        Path(args.json).write_text(json.dumps({"target": args.target, "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
