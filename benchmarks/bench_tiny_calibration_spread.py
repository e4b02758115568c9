"""The bed-to-bed spread of the tiny calibration through LAMMPS
(``tests/calibrate/test_calibration_lammps.py``, smoke preset).

    .venv/bin/python benchmarks/bench_tiny_calibration_spread.py --seeds 1,2,3,4,5

Runs the test's calibration (one point, no sand / dry 10 kg / moist 10 kg,
targets +- 8 rpm) with each bed seed (``Settings.seed``; the test uses the
default, 1) and prints the largest |model - target| against the test's bound
(the calibration's tolerance + 3 x 8 rpm), the 2 % CED and the runs taken.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "tests" / "calibrate"))
    from test_calibration_lammps import tiny_targets  # the test's own targets

    from sandcal.calibrate import Settings, calibrate
    from sandcal.dem import Simulator

    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_tiny_cal_"))
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        sim = Simulator(preset="smoke", workdir=work / f"dem{seed}")
        ds = calibrate(
            tiny_targets(),
            sim,
            cache=work / f"runs{seed}",
            settings=Settings(t_stall_guess=3.0, max_runs=16, seed=seed),
        )
        worst = float(np.nanmax(np.abs(ds.difference.values)))
        bound = ds.attrs["tolerance_rpm"] + 3 * 8.0
        row = {
            "seed": seed,
            "max_abs_difference": worst,
            "bound": bound,
            "ced_2pct": float(ds.ced.sel(moisture=2.0)),
            "runs": int(ds.attrs["n_simulations_new"]),
            "failed": int(ds.attrs["n_failed"]),
            "difference": {
                f"{float(m):g}%/{float(k):g}kg": float(ds.difference.sel(moisture=m, mass=k).item())
                for m in ds.moisture.values
                for k in ds.mass.values
                if np.isfinite(ds.difference.sel(moisture=m, mass=k).values).all()
            },
        }
        rows.append(row)
        print(
            f"seed {seed}: max |model - target| {worst:5.1f} rpm (bound {bound:.1f}), "
            f"CED 2 % {row['ced_2pct']:.0f} J/m^3, {row['runs']} runs; "
            + ", ".join(f"{k} {v:+.1f}" for k, v in row["difference"].items()),
            flush=True,
        )
    v = np.array([r["max_abs_difference"] for r in rows])
    print(f"max |model - target| over seeds: mean {v.mean():.1f}, sd {v.std(ddof=1):.1f} rpm")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
