"""The lab's protocol as one run: three cold runs against one 3-stage run.

    .venv/bin/python benchmarks/bench_stages.py                  # fast, 0 %, 10 kg
    .venv/bin/python benchmarks/bench_stages.py --preset smoke   # a quick check
    # step 14's drives (make demo at 44d6417), 2 % moisture at its answer
    .venv/bin/python benchmarks/bench_stages.py --mass 10 --bulk-density 1045 \
        --drives 0.265436,2.0403,0.190396,2.66133,0.148367,3.1829 --json out.json

The default drives are the 300 / 400 / 500 kPa points of the fast calibration
(``benchmarks/calibrations/fast_cal2a_model_vs_experiment.csv``); ``--drives``
gives three others (period [s], T_stall [N m] each, in increasing pressure).
On one bed (CED ``--ced``, default 0; bulk density ``--bulk-density``, default
1550 kg/m^3, dry sand; seed 1) the script runs

(i)  the three drives as three cold runs, each from rest in the settled bed
     (today's path), and
(ii) one staged run that steps the same bed through the three drives in
     increasing order, each stage from the end of the one before,

one after the other on one MPI rank, and prints for each drive the steady rpm
± se of both, their difference in combined standard errors, the simulated and
wall time, and the speed-up of (ii) over (i). The bed is filled before either
is timed, so neither pays for it. Wall times are noisy on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

from sandcal.dem import Simulator
from sandcal.seam import SimParams

DRIVES = {300: (0.264774, 1.67892), 400: (0.19005, 2.32073), 500: (0.148107, 2.81277)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast", choices=("fast", "smoke", "r3mm"))
    ap.add_argument("--mass", type=float, default=10.0, help="sand mass [kg]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--bulk-density", type=float, default=1550.0, help="[kg/m^3]")
    ap.add_argument("--ced", type=float, default=0.0, help="[J/m^3]")
    ap.add_argument("--drives", default=None, help="P1,T1,P2,T2,P3,T3 (default: DRIVES)")
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    drives = DRIVES
    if args.drives:
        v = [float(x) for x in args.drives.split(",")]
        if len(v) != 6 or min(v) <= 0:
            raise SystemExit(f"--drives {args.drives!r}: expected six positive numbers")
        drives = {k: (v[2 * i], v[2 * i + 1]) for i, k in enumerate(DRIVES)}
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_stages_"))
    sim = Simulator(args.preset, workdir=work)
    ps = [
        SimParams(
            args.mass, args.ced, period, t_stall, seed=args.seed, bulk_density=args.bulk_density
        )
        for period, t_stall in drives.values()
    ]
    sim.ensure_bed(ps[0])  # fill once, before anything is timed

    cold, cold_wall = [], []
    for p in ps:
        t0 = time.perf_counter()
        cold.append(sim(p))
        cold_wall.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    staged = sim.run_stages(ps)
    staged_wall = time.perf_counter() - t0

    print(
        f"# staged vs cold runs, preset {args.preset}, {args.mass:g} kg, CED {args.ced:g} J/m^3, "
        f"bulk density {args.bulk_density:g} kg/m^3, seed {args.seed}, 1 MPI rank; workdir {work}"
    )
    print(
        "| pressure [kPa] | period [s] | T_stall [N m] | cold rpm | cold t [s] | cold wall [s] "
        "| staged rpm | staged t [s] | staged wall [s] | staged - cold [rpm] | in se |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for (kpa, (period, t_stall)), c, w, s in zip(
        drives.items(), cold, cold_wall, staged + [None] * 3, strict=False
    ):
        if s is None or not (c.ok and s.ok):
            why = c.reason if not c.ok else (s.reason if s is not None else "not run")
            print(f"| {kpa} | {period} | {t_stall} | failed: {why} |")
            continue
        diff = s.rpm - c.rpm
        se = math.hypot(c.rpm_se, s.rpm_se)
        print(
            f"| {kpa} | {period} | {t_stall} | {c.rpm:.1f} ± {c.rpm_se:.1f} | "
            f"{c.extra['t_end']:.2f} | {w:.1f} | {s.rpm:.1f} ± {s.rpm_se:.1f} | "
            f"{s.extra['t_end']:.2f} | {s.wall_s:.1f} | {diff:+.1f} | {diff / se:+.2f} |"
        )
    total_cold = sum(cold_wall)
    t_cold = sum(c.extra.get("t_end", math.nan) for c in cold)
    t_staged = sum(s.extra.get("t_end", math.nan) for s in staged)
    print(f"three cold runs: {total_cold:.1f} s wall, {t_cold:.2f} s simulated")
    print(f"one 3-stage run: {staged_wall:.1f} s wall, {t_staged:.2f} s simulated")
    print(f"speed-up of the staged run: {total_cold / staged_wall:.2f} x")
    if args.json:

        def res(r):
            keys = ("status", "rpm", "rpm_se", "sand_torque", "wall_s")
            return {k: getattr(r, k) for k in keys} | {"t_end": r.extra.get("t_end")}

        out = {
            "preset": args.preset,
            "mass_kg": args.mass,
            "ced_J_m3": args.ced,
            "bulk_density_kg_m3": args.bulk_density,
            "seed": args.seed,
            "drives": {str(k): list(v) for k, v in drives.items()},
            "cold": [res(r) for r in cold],
            "cold_wall_s": cold_wall,
            "staged": [res(r) for r in staged],
            "staged_wall_s": staged_wall,
        }
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0 if all(r.ok for r in cold + staged) and len(staged) == 3 else 1


if __name__ == "__main__":
    raise SystemExit(main())
