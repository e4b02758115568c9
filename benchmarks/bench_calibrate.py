"""Benchmark of `sandcal calibrate`: DEM runs used and wall time.

    python benchmarks/bench_calibrate.py                 # analytic stand-in, 8 target seeds
    python benchmarks/bench_calibrate.py --preset fast   # also LAMMPS on the bundled data

The stand-in part calibrates the report's selection (3 pressures x 3
moistures, 36 points) against targets made from the stand-in's known answer
plus noise, and prints the runs, the wall time and how far each estimate is
from the truth in standard errors. With --preset, the LAMMPS calibration runs
through the CLI in a scratch copy of the current folder's processed/
trendlines (so the real cache is not touched unless --in-place).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def standin(seeds: int) -> None:
    from sandcal.calibrate import calibrate
    from sandcal.standin import DEFAULT_TRUTH, StandIn, make_targets

    sim = StandIn()
    runs, walls = [], []
    print("seed  runs  wall[s]  RMS[rpm]  max|z| period  T_stall  CED")
    for seed in range(seeds):
        targets = make_targets(sim, seed=seed)
        t0 = time.perf_counter()
        ds = calibrate(targets, sim)
        wall = time.perf_counter() - t0
        z = {}
        for name in ("period", "t_stall"):
            true = np.array([getattr(DEFAULT_TRUTH, name)[float(p)] for p in ds.point.values])
            z[name] = np.max(np.abs((ds[name].values - true) / ds[f"{name}_se"].values))
        wet = ds.moisture.values > 0
        true = np.array([DEFAULT_TRUTH.ced[float(m)] for m in ds.moisture.values[wet]])
        z["ced"] = np.max(np.abs((ds.ced.values[wet] - true) / ds.ced_se.values[wet]))
        n = ds.attrs["n_simulations_new"]
        runs.append(n)
        walls.append(wall)
        print(
            f"{seed:4d}  {n:4d}  {wall:7.2f}  {ds.attrs['rms_difference']:8.1f}  "
            f"{z['period']:6.1f}  {z['t_stall']:7.1f}  {z['ced']:4.1f}"
        )
    print(
        f"stand-in: runs {min(runs)}-{max(runs)} (mean {np.mean(runs):.1f}, goal <= 40), "
        f"wall {np.mean(walls):.2f} s per calibration"
    )


def lammps(preset: str, workers: int, in_place: bool) -> None:
    here = Path.cwd()
    trend = here / "processed" / "trendlines.nc"
    if not trend.exists():
        print(f"no {trend}: run 'sandcal fit' first (skipping the LAMMPS benchmark)")
        return
    if in_place:
        work = here
    else:
        work = Path(tempfile.mkdtemp(prefix="sandcal-bench-"))
        (work / "processed").mkdir()
        shutil.copy2(trend, work / "processed" / "trendlines.nc")
    cmd = [
        sys.executable,
        "-m",
        "sandcal",
        "calibrate",
        "--preset",
        preset,
        "--workers",
        str(workers),
        "--no-figures",
    ]
    t0 = time.perf_counter()
    rc = subprocess.call(cmd, cwd=work, env={**os.environ, "SANDCAL_NO_PROGRESS": "1"})
    print(f"LAMMPS {preset}: exit {rc}, wall {time.perf_counter() - t0:.0f} s, folder {work}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--preset", choices=("smoke", "fast", "r3mm"), default=None)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--in-place", action="store_true")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    standin(args.seeds)
    if args.preset:
        lammps(args.preset, args.workers, args.in_place)


if __name__ == "__main__":
    main()
