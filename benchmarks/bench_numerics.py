"""Does a numerical setting change the answer? Steady rpm of several bed seeds per variant.

    .venv/bin/python benchmarks/bench_numerics.py                     # fast, 3 points, 3 seeds
    .venv/bin/python benchmarks/bench_numerics.py --variants neighbor=bin,neighbor=multi \\
        --seeds 1,2,3,4,5 --workers 2 --out numerics_fast.json

The default compares the decks before this work (``stable_contacts=false+
neighbor=bin``: newton on, atoms sorted, one cutoff) with today's.

A variant is a list of ``numerics`` settings joined with ``+``
(``neighbor=multi+dt_fraction=0.2``); the first variant is today's path.
Every variant runs the same points, each with the same bed seeds, to the
steady state, from rest (one MPI rank per run, ``--workers`` runs side by
side). A variant fills its own beds: the fill deck uses the same settings,
so "the same seed" is a different bed in each variant, and the comparison is
between the means over the seeds, against the bed-to-bed scatter:

    z = (mean_variant - mean_today) / sqrt(se_variant^2 + se_today^2),

se the standard error of the mean over the seeds (sample standard deviation
of the seeds' steady rpm / sqrt(n)). The script prints one row per variant
and point, and the wall time of the runs, so the speed-up is measured in the
same run as the answer.

The points default to the verified ``fast`` calibration of the bundled
campaign (``benchmarks/calibrations/fast_verified_summary.txt``): the 400 kPa
drive (period 0.18993 s, stall torque 2.225 N m) at 0 % / 10 kg, 0 % /
12.5 kg and 4 % / 7.5 kg (CED 52,960 J/m^3, bulk density 1107 kg/m^3).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from sandcal.dem import Simulator
from sandcal.seam import SimParams

# (name, mass [kg], CED [J/m^3], bulk density [kg/m^3])
POINTS = {
    "0%/10kg": (10.0, 0.0, 1550.0),
    "0%/12.5kg": (12.5, 0.0, 1550.0),
    "4%/7.5kg": (7.5, 52960.5, 1107.3),
}
DRIVE_400 = (0.18993334, 2.225021)


def variant_config(text: str) -> dict:
    num: dict = {}
    for part in text.split("+"):
        k, v = part.split("=")
        if v in ("true", "false"):
            num[k] = v == "true"
        else:
            num[k] = v if k == "neighbor" else float(v)
    return {"numerics": num}


def summary(rpms: list[float]) -> tuple[float, float]:
    m = statistics.fmean(rpms)
    se = statistics.stdev(rpms) / len(rpms) ** 0.5 if len(rpms) > 1 else float("nan")
    return m, se


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument(
        "--variants",
        default="stable_contacts=false+neighbor=bin,stable_contacts=true+neighbor=multi",
    )
    ap.add_argument("--points", default=",".join(POINTS))
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--out", default=None, help="write the per-run results as JSON here")
    args = ap.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_numerics_"))
    variants = args.variants.split(",")
    points = args.points.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    period, t_stall = DRIVE_400

    def one(job):
        v, pt, seed = job
        mass, ced, bulk = POINTS[pt]
        sim = Simulator(
            args.preset,
            config=variant_config(v),
            workdir=work / v.replace("=", "").replace("+", "_"),
            bed_cache=work / "beds",
        )
        t0 = time.perf_counter()
        res = sim(SimParams(mass, ced, period, t_stall, seed=seed, bulk_density=bulk))
        wall = time.perf_counter() - t0
        row = dict(variant=v, point=pt, seed=seed, ok=res.ok, rpm=res.rpm, rpm_se=res.rpm_se)
        fill = float(res.extra.get("fill_wall_s", 0.0))  # the bed's fill (once per bed)
        lmp = float(res.extra.get("lammps_wall_s", wall))
        row.update(steady=bool(res.steady), wall_s=lmp, call_s=wall, fill_s=fill)
        row["t_sim"] = float(res.extra.get("t_end", 0.0))
        row["reason"] = res.reason
        print(
            f"{v:34s} {pt:10s} seed {seed}: {res.rpm:7.1f} ± {res.rpm_se:5.1f} rpm "
            f"steady {res.steady}, {row['t_sim']:.2f} s simulated in {lmp:5.0f} s",
            flush=True,
        )
        return row

    jobs = [(v, pt, s) for s in seeds for pt in points for v in variants]
    with ThreadPoolExecutor(args.workers) as ex:
        rows = list(ex.map(one, jobs))
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    print(f"\n{args.preset}, 400 kPa drive, seeds {args.seeds}, {args.workers} runs side by side")
    print(
        f"{'variant':34s} {'point':10s} {'mean rpm':>9s} {'se':>5s} {'diff':>7s} {'z':>5s} "
        f"{'wall [s]':>9s} {'speed-up':>8s}"
    )
    for pt in points:
        base = [r for r in rows if r["point"] == pt and r["variant"] == variants[0] and r["ok"]]
        mb, sb = summary([r["rpm"] for r in base])
        wb = sum(r["wall_s"] for r in base)
        for v in variants:
            rs = [r for r in rows if r["point"] == pt and r["variant"] == v and r["ok"]]
            if not rs:
                print(f"{v:34s} {pt:10s} all runs failed")
                continue
            m, se = summary([r["rpm"] for r in rs])
            w = sum(r["wall_s"] for r in rs)
            z = (m - mb) / (se**2 + sb**2) ** 0.5 if v != variants[0] else 0.0
            print(
                f"{v:34s} {pt:10s} {m:9.1f} {se:5.1f} {m - mb:+7.1f} {z:+5.2f} "
                f"{w:9.0f} {wb / w:8.2f}"
            )
    tot = {v: sum(r["wall_s"] for r in rows if r["variant"] == v) for v in variants}
    print("total wall time of the runs: " + ", ".join(f"{v} {t:.0f} s" for v, t in tot.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
