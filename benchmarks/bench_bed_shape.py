"""The shape of a settled bed: a level fill against sand poured over the middle.

    .venv/bin/python benchmarks/bench_bed_shape.py --preset fast --points 2:7.5,2:10 \\
        --pour 0,0.169 --bulk-density bulk.csv

For each point (``moisture:mass``, CED 0: the fill's shape only) and each
``fill.pour_radius`` (0: the whole drum, today's level fill), fills the bed
and prints its height profile: the equivalent height of the sand in each
annulus, ``h_i = V_i / (phi A_i)`` (V_i the spheres' volume whose centres lie
in the annulus, A_i its area, phi the preset's packing fraction), so that a
level bed reads the same at every radius and a heap reads high in the
middle. The paddle spans the radii 10-135 mm and the heights
``clearance``..``clearance + blade_height`` above the floor.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np
from _settings import add_set_option, settings  # benchmarks/
from bench_fidelity import pairs  # the sibling scripts (benchmarks/)
from bench_packing import bed_xyzr

from sandcal.dem import Simulator
from sandcal.io.labdata import read_bulk_density
from sandcal.seam import SimParams

EDGES_MM = (0, 30, 60, 90, 110, 135, 160, 190, 227.5)


def profile(xyzr: np.ndarray, phi: float, edges_m) -> np.ndarray:
    """Equivalent sand height in each annulus between *edges_m* [m]."""
    rho = np.hypot(xyzr[:, 0], xyzr[:, 1])
    vol = 4.0 / 3.0 * math.pi * xyzr[:, 3] ** 3
    edges = np.asarray(edges_m)
    v, _ = np.histogram(rho, bins=edges, weights=vol)
    area = math.pi * np.diff(edges**2)
    return v / (phi * area)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--points", default="2:7.5,2:10", help="moisture:mass,...")
    ap.add_argument("--pour", default="0,0.169", help="fill.pour_radius values [m]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--bulk-density", default="labdata/bulk_density.csv")
    add_set_option(ap)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_bed_shape_"))
    bulk = read_bulk_density(args.bulk_density)
    edges = np.array(EDGES_MM) / 1000.0
    rows = []
    annuli = zip(EDGES_MM[:-1], EDGES_MM[1:], strict=True)
    print("annuli [mm]: " + " ".join(f"{a:g}-{b:g}" for a, b in annuli))
    for pour in (float(v) for v in args.pour.split(",")):
        cfg = settings(args.set)
        cfg.setdefault("fill", {})["pour_radius"] = pour
        sim = Simulator(args.preset, config=cfg, workdir=work / f"pour{pour:g}")
        phi = sim.cfg["sand"]["packing_fraction"]
        for mo, m in pairs(args.points):
            p = SimParams(m, 0.0, 0.2, 2.0, seed=args.seed, bulk_density=bulk.get(mo, 0.0))
            path, meta = sim.ensure_bed(p)
            h = profile(bed_xyzr(path), phi, edges)
            rows.append(
                {
                    "pour_radius": pour,
                    "moisture": mo,
                    "mass": m,
                    "fill_s": meta["wall_s"],
                    "height_mm": [round(1000 * v, 1) for v in h],
                }
            )
            print(
                f"pour {pour:5.3f} m  {mo:g} % {m:5.1f} kg  h [mm]: "
                + " ".join(f"{1000 * v:5.1f}" for v in h)
                + f"   (fill {meta['wall_s']:.0f} s)"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
