"""Does a run's rpm settle, or does it still drift when the rule calls it steady?

    .venv/bin/python benchmarks/bench_drift.py --preset fast --t-max 8 \\
        --points 0:10,2:7.5,4:10 --drive 0.18993,2.225 --seeds 1,2 --workers 2 \\
        --json drift.json

Each point (``moisture:mass``; the CED of the study's Table 8, the bulk density
of ``labdata/bulk_density.csv``) runs to ``--t-max`` without stopping early
(``steady.t_max`` = that, and a precision target no run meets, so the rule
never halts it), with the impeller's axis held (``numerics.hold_axis``;
without it the impeller tilts after about 2.5 s, ``--unheld``). Printed per
run: the rpm at which today's rule would have stopped (the steady-state rule
applied to the series cut at each batch, as LAMMPS applies it) and when, the
means of consecutive ``--span`` windows over the whole run, and the slope over
its second half [rpm/s] with its standard error (a least-squares line through
the batch means). A slope several standard errors from 0 means the rpm was
still moving at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import xarray as xr
from _settings import add_set_option, bulk_density, drive, settings  # benchmarks/
from bench_fidelity import STUDY_CED, pairs  # the sibling script (benchmarks/)

from sandcal.dem import Simulator
from sandcal.dem.steady import batch_means, first_pass
from sandcal.io.labdata import read_bulk_density
from sandcal.io.lammps import read_ave_time
from sandcal.seam import SimParams


def first_stop(t, y, rule) -> tuple[float, float]:
    """Where today's rule (no precision target) stops the run: (time [s], rpm)."""
    b = batch_means(t, y, rule.t_start, rule.batch)
    j = first_pass(b, rule)
    if j is None:
        return math.nan, math.nan
    return rule.t_start + j * rule.batch, float(b[j - 2 * rule.window : j].mean())


def late_slope(t, y, batch: float) -> tuple[float, float]:
    """Least-squares slope [rpm/s] and its standard error over the second half
    of the run, through the batch means of length *batch*."""
    half = t[-1] / 2
    b = batch_means(t, y, half, batch)
    if b.size < 3:
        return math.nan, math.nan
    x = half + batch * (np.arange(b.size) + 0.5)
    coef, cov = np.polyfit(x, b, 1, cov=True)
    return float(coef[0]), float(math.sqrt(cov[0, 0]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--t-max", type=float, default=8.0)
    ap.add_argument("--span", type=float, default=0.5, help="window of the printed means [s]")
    ap.add_argument("--points", default="0:10,2:7.5,4:10", help="moisture:mass,...")
    ap.add_argument(
        "--drive",
        action="append",
        default=None,
        help="period [s],T_stall [N m]; repeatable, the drives run on the same beds side by side",
    )
    ap.add_argument("--seeds", default="1")
    ap.add_argument(
        "--unheld",
        action="store_true",
        help="numerics.hold_axis = false: the impeller's own inertia, which tilts after ~2.5 s",
    )
    ap.add_argument(
        "--bulk-density",
        action="append",
        default=[],
        metavar="MOISTURE:KG_M3",
        help="the bulk density at a moisture instead of the table's (repeatable)",
    )
    add_set_option(ap)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    drives = [drive(d) for d in (args.drive or ["0.18993,2.225"])]
    bulk = read_bulk_density("labdata/bulk_density.csv")
    bulk.update(bulk_density(item) for item in args.bulk_density)
    cfg = {"steady": {"t_max": args.t_max, "se_target": 1e-6}}
    cfg["numerics"] = {"hold_axis": not args.unheld}
    settings(args.set, cfg)
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_drift_"))  # the input is good
    sim = Simulator(args.preset, config=cfg, workdir=work)
    plain = Simulator(args.preset).rule(SimParams(1.0, 0.0, *drives[0]))
    points = pairs(args.points)
    jobs = [
        (mo, SimParams(m, STUDY_CED[mo], period, t_stall, seed=int(s), bulk_density=bulk[mo]))
        for period, t_stall in drives
        for mo, m in points
        for s in args.seeds.split(",")
    ]
    for _mo, p in jobs:  # fill each bed once, before the runs race for it
        sim.ensure_bed(p)

    def one(job):
        mo, p = job
        res = sim(p)
        folder = Path(res.workdir)
        if (folder / "series.nc").exists():
            ds = xr.open_dataset(folder / "series.nc")
            t, y = ds["time"].values, ds["rpm"].values
        else:  # a failed run: its series up to the failure
            names, data = read_ave_time(folder / "series.dat")
            t = data[:, names.index("TimeStep")] * sim.run_values(p)["dt"]
            y = data[:, names.index("rpm")]
        t_stop, rpm_stop = first_stop(t, y, plain)
        means = batch_means(t, y, 0.0, args.span)
        slope, slope_se = late_slope(t, y, plain.batch)
        return {
            "moisture": mo,
            "mass": p.mass,
            "seed": p.seed,
            "period": p.period,
            "t_stall": p.t_stall,
            "status": res.status,
            "reason": res.reason,
            "t_end": float(t[-1]),
            "today_stop_s": t_stop,
            "today_rpm": rpm_stop,
            "means": [float(v) for v in means],
            "last_half_rpm": float(y[t > t[-1] / 2].mean()),
            "late_slope_rpm_per_s": slope,
            "late_slope_se": slope_se,
            "lammps_wall_s": res.extra.get("lammps_wall_s"),
        }

    with ThreadPoolExecutor(args.workers) as ex:
        rows = list(ex.map(one, jobs))
    print(f"{args.preset}, runs to {args.t_max} s")
    for r in rows:
        means = " ".join(f"{v:.0f}" for v in r["means"])
        print(
            f"drive {r['period']} s / {r['t_stall']} N m: "
            f"{r['moisture']:3g} % {r['mass']:5g} kg seed {r['seed']}: today's rule stops at "
            f"{r['today_stop_s']:.2f} s with {r['today_rpm']:.1f} rpm; second half "
            f"{r['last_half_rpm']:.1f} rpm, slope {r['late_slope_rpm_per_s']:+.1f} ± "
            f"{r['late_slope_se']:.1f} rpm/s; means per {args.span:g} s: {means}; "
            f"{r['status']} {r['reason']}",
            flush=True,
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
