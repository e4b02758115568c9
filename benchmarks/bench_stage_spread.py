"""The bed-to-bed spread of the staged-against-cold difference that
``tests/test_dem_stages_lammps.py`` bounds (smoke preset).

    .venv/bin/python benchmarks/bench_stage_spread.py --seeds 1,2,3,4,5

For each bed seed, the test's fixture: a 2-stage run at 15 kg (drives
0.19005 s / 4.5 N m, then 0.148107 s / 5.5 N m), the cold run at each drive,
and a warm start of the second drive from stage 1's saved end state. Prints
per seed stage 2 − cold and warm − cold [rpm] with the test's bound for each
(2 combined standard errors + the test's ``BED_SCATTER_RPM``), then the mean
and standard deviation of each difference over the seeds: the scatter the
test's bound must cover when the beds change (a new fill, another LAMMPS).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from sandcal.dem import Simulator
from sandcal.seam import SimParams

MASS, DRIVES = 15.0, [(0.19005, 4.5), (0.148107, 5.5)]  # tests/test_dem_stages_lammps.py
BED_SCATTER_RPM = 8.4


def one_bed(sim: Simulator, seed: int) -> dict:
    ps = [SimParams(MASS, 0.0, a, b, bulk_density=1550.0, seed=seed) for a, b in DRIVES]
    staged = sim.run_stages(ps)
    cold = [sim(p) for p in ps]
    warm = sim(replace(ps[1], start=staged[0].extra["end_state"]))
    s2, c2 = staged[1], cold[1]

    def bound(a, b):
        return 2 * math.hypot(a.rpm_se, b.rpm_se) + BED_SCATTER_RPM

    return {
        "seed": seed,
        "ok": all(r.ok for r in [*staged, *cold, warm]),
        "cold_rpm": [c.rpm for c in cold],
        "staged_minus_cold": s2.rpm - c2.rpm,
        "staged_bound": bound(s2, c2),
        "warm_minus_cold": warm.rpm - c2.rpm,
        "warm_bound": bound(warm, c2),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_stage_spread_"))
    sim = Simulator("smoke", workdir=work)
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        row = one_bed(sim, seed)
        rows.append(row)
        print(
            f"seed {seed}: cold {row['cold_rpm'][0]:6.1f} / {row['cold_rpm'][1]:6.1f} rpm; "
            f"stage 2 - cold {row['staged_minus_cold']:+6.1f} (bound {row['staged_bound']:.1f}); "
            f"warm - cold {row['warm_minus_cold']:+6.1f} (bound {row['warm_bound']:.1f})"
            + ("" if row["ok"] else "  (a run failed)"),
            flush=True,
        )
    for key in ("staged_minus_cold", "warm_minus_cold"):
        v = np.array([r[key] for r in rows])
        print(
            f"{key}: mean {v.mean():+.1f}, sd {v.std(ddof=1):.1f},"
            f" max |.| {np.abs(v).max():.1f} rpm"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
