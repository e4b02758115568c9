"""Measured packing fraction of a settled bed in the drum, per preset.

    .venv/bin/python benchmarks/bench_packing.py                    # smoke, fast, r3mm at 10 kg
    .venv/bin/python benchmarks/bench_packing.py --presets fast --masses 7.5,10,12.5 --seeds 1,2

The model sets the particle density from the bulk density,
``rho_p = rho_bulk / phi``, so that a bed of mass m stands at the height its
bulk density gives, ``h = m / (rho_bulk pi R^2)``, for every sphere size
(see docs/model.md, "Bed"). ``phi`` is the packing fraction the preset's
fill actually produces in the drum. This script measures it:

- fill a bed with the preset (the same fill the runs use),
- read the settled positions from the bed restart,
- bed height ``h = 2 <z>`` (mean height of the sphere centres of a level bed
  is half its height), packing fraction ``phi = sum V_i / (pi R^2 h)``.

It prints one line per bed and the mean per preset: the values to put in
``sand.packing_fraction`` of ``defaults.toml``. With ``--bulk-density`` set,
the beds are filled with the derived particle density instead, and the
script prints how close the measured bulk density ``m / (pi R^2 h)`` comes to
the requested one (the check that the mechanism works).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from _settings import add_set_option, settings  # benchmarks/

from sandcal.dem import Simulator, engine
from sandcal.dem import config as cf
from sandcal.seam import SimParams


def bed_xyzr(restart: Path) -> np.ndarray:
    """x, y, z and radius of the sand spheres (type 1) of a bed restart [m]."""
    engine.preload_mpi()
    import lammps

    lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    try:
        lmp.command(f"read_restart {restart}")
        x = np.array(lmp.numpy.extract_atom("x"))
        r = np.array(lmp.numpy.extract_atom("radius"))
        t = np.array(lmp.numpy.extract_atom("type"))
    finally:
        lmp.close()
    sand = t == 1
    return np.column_stack([x[sand], r[sand]])


def bed_positions(restart: Path) -> tuple[np.ndarray, np.ndarray]:
    """z and radius of the sand spheres (type 1) of a bed restart [m]."""
    xyzr = bed_xyzr(restart)
    return xyzr[:, 2], xyzr[:, 3]


def packing(z: np.ndarray, r: np.ndarray, drum_radius: float) -> tuple[float, float]:
    """Bed height ``2 <z>`` [m] and packing fraction ``sum V / (pi R^2 h)`` [1]."""
    h = 2.0 * float(np.mean(z))
    vol = float(np.sum(4.0 / 3.0 * math.pi * r**3))
    return h, vol / (math.pi * drum_radius**2 * h)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="smoke,fast,r3mm")
    ap.add_argument("--masses", default="10")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--bulk-density", type=float, default=0.0, help="fill at this bulk density")
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None, help="also write the results here")
    add_set_option(ap)
    args = ap.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_packing_"))
    masses = [float(m) for m in args.masses.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    out = []
    for preset in args.presets.split(","):
        sim = Simulator(preset, config=settings(args.set) or None, workdir=work / preset)
        R = sim.cfg["drum"]["diameter"] / 2
        phis = []
        for m in masses:
            for seed in seeds:
                p = SimParams(m, 0.0, 0.2, 1.0, seed=seed, bulk_density=args.bulk_density)
                t0 = time.perf_counter()
                path, meta = sim.ensure_bed(p)
                z, r = bed_positions(path)
                h, phi = packing(z, r, R)
                rho_p = cf.particle_density(sim.cfg, args.bulk_density)
                bulk = float(
                    len(z) * 4 / 3 * math.pi * np.mean(r**3) * rho_p / (math.pi * R**2 * h)
                )
                phis.append(phi)
                row = {
                    "preset": preset,
                    "set": args.set,
                    "mass_kg": m,
                    "seed": seed,
                    "n_sand": int(len(z)),
                    "particle_density": rho_p,
                    "bed_height_mm": 1e3 * h,
                    "packing_fraction": phi,
                    "bulk_density_measured": bulk,
                    "bulk_density_requested": args.bulk_density,
                    "fill_wall_s": time.perf_counter() - t0,
                }
                out.append(row)
                print(
                    f"{preset:7s} {m:6.2f} kg seed {seed}: {len(z):6d} spheres, "
                    f"rho_p {rho_p:7.1f}, "
                    f"h = {1e3 * h:6.2f} mm, phi = {phi:.4f}, bulk density {bulk:7.1f} kg/m^3 "
                    f"(fill {row['fill_wall_s']:.0f} s)",
                    flush=True,
                )
        print(
            f"{preset}: mean packing fraction {np.mean(phis):.4f} over {len(phis)} beds", flush=True
        )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
