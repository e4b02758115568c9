"""Steady rpm of the LAMMPS model at chosen points: coarse-graining and bed-to-bed scatter.

    # fast vs r3mm at the same drive (400 kPa of the fast calibration), three points
    .venv/bin/python benchmarks/bench_fidelity.py --presets fast,r3mm \\
        --points 0:10,2:7.5,4:10 --drive 0.1903,2.587 --json cg.json

    # bed-to-bed scatter: 5 bed seeds at a free, a contact and a near-stall point
    .venv/bin/python benchmarks/bench_fidelity.py --presets fast --seeds 1,2,3,4,5 \\
        --points 0:7.5,0:10,0:12.5 --drive 0.1903,2.587 --json scatter.json

Each run's line also gives its settled bed's height (``2 <z>``, as
``bench_packing.py``). A point is ``moisture:mass``; its CED comes from ``--ced`` (default the
study's Table 8: 0 / 5000 / 9000 J/m^3 at 0 / 2 / 4 %) and its bulk density
from ``labdata/bulk_density.csv``. Runs go ``--workers`` at a time, one MPI
rank each. Prints one line per run (rpm ± its standard error, sand torque,
wall time), then per preset and point the mean over seeds, the bed-to-bed
standard deviation and, with two presets, the difference between them in
standard errors.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from _settings import drive  # benchmarks/
from bench_packing import bed_positions, packing  # the sibling script (benchmarks/)

from sandcal.dem import Simulator
from sandcal.io.labdata import read_bulk_density
from sandcal.seam import SimParams

STUDY_CED = {0.0: 0.0, 2.0: 5000.0, 4.0: 9000.0}


def pairs(text: str) -> list[tuple[float, float]]:
    """``"0:10,2:7.5"`` -> ``[(0.0, 10.0), (2.0, 7.5)]`` (``--points``, ``--ced``)."""
    return [tuple(float(v) for v in item.split(":")) for item in text.split(",")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="fast")
    ap.add_argument("--points", default="0:10,2:7.5,4:10", help="moisture:mass,...")
    ap.add_argument("--ced", default=None, help="moisture:CED,... (default Table 8)")
    ap.add_argument("--drive", default="0.1903,2.587", help="period [s],T_stall [N m]")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--bulk-density", default="labdata/bulk_density.csv")
    ap.add_argument("--config", default=None, help="TOML overrides for every preset")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_fidelity_"))
    period, t_stall = drive(args.drive)
    ced = {**STUDY_CED, **dict(pairs(args.ced))} if args.ced else STUDY_CED
    bulk = read_bulk_density(args.bulk_density) if args.bulk_density else {}
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = []
    for preset in args.presets.split(","):
        sim = Simulator(preset, config=args.config, workdir=work / preset)
        for mo, m in pairs(args.points):
            for seed in seeds:
                p = SimParams(
                    m, ced[mo], period, t_stall, seed=seed, bulk_density=bulk.get(mo, 0.0)
                )
                jobs.append((preset, mo, sim, p))

    # the bed is read with the in-process LAMMPS library: one at a time (two
    # threads in it at once abort mpich: "MPIR_Free_contextid ... not in use")
    inproc = threading.Lock()

    def one(job):
        preset, mo, sim, p = job
        res = sim(p)
        bed = sim._bed_path(p)
        height = math.nan
        if bed.exists():  # the settled bed's height 2 <z> (bench_packing.py)
            with inproc:
                z, r = bed_positions(bed)
            height, _ = packing(z, r, sim.cfg["drum"]["diameter"] / 2)
        row = {
            "preset": preset,
            "moisture": mo,
            "mass": p.mass,
            "ced": p.ced,
            "bulk_density": p.bulk_density,
            "seed": p.seed,
            "period": p.period,
            "t_stall": p.t_stall,
            "status": res.status,
            "steady": bool(res.steady),
            "rpm": res.rpm,
            "rpm_se": res.rpm_se,
            "sand_torque": res.sand_torque,
            "t_end": res.extra.get("t_end"),
            "n_sand": res.extra.get("n_sand"),
            "bed_height_mm": 1e3 * height,
            "wall_s": res.wall_s,
            "lammps_wall_s": res.extra.get("lammps_wall_s"),
            "reason": res.reason,
        }
        print(
            f"{preset:6s} {mo:3g} % {p.mass:5g} kg seed {p.seed}: "
            f"{res.rpm:7.1f} ± {res.rpm_se:4.1f} rpm"
            f" (steady {res.steady}), sand torque {res.sand_torque:.3f} N m, "
            f"{row['n_sand']} spheres, bed {row['bed_height_mm']:.1f} mm, "
            f"t_end {row['t_end']}, wall {res.wall_s:.0f} s {res.reason}",
            flush=True,
        )
        return row

    with ThreadPoolExecutor(args.workers) as ex:
        rows = list(ex.map(one, jobs))
    print("\nper preset and point (mean over seeds, bed-to-bed sd, mean run se):")
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["moisture"], r["mass"]), {}).setdefault(r["preset"], []).append(r)
    summary = []
    for (mo, m), by in sorted(groups.items()):
        line = [f"{mo:3g} % {m:5g} kg:"]
        stats = {}
        for preset, rs in by.items():
            v = np.array([r["rpm"] for r in rs], float)
            se = np.array([r["rpm_se"] for r in rs], float)
            mean = float(np.nanmean(v))
            sd = float(np.nanstd(v, ddof=1)) if np.sum(np.isfinite(v)) > 1 else math.nan
            err = sd / math.sqrt(len(v)) if math.isfinite(sd) else float(np.nanmean(se))
            stats[preset] = (mean, err)
            line.append(
                f"{preset} {mean:6.1f} (sd {sd:4.1f}, se {np.nanmean(se):3.1f}, n {len(v)})"
            )
            summary.append(
                {"moisture": mo, "mass": m, "preset": preset, "mean": mean, "sd": sd, "n": len(v)}
            )
        if len(stats) == 2:
            (a, ea), (b, eb) = stats.values()
            line.append(f"diff {a - b:+6.1f} rpm = {(a - b) / math.hypot(ea, eb):+.1f} se")
        print("  ".join(line), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": rows, "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
