"""A settled bed run as it was saved and sorted by position once: speed and disturbance.

    .venv/bin/python benchmarks/bench_sorted_bed.py BEDDIR [--time 0.05]

BEDDIR is a bed folder of the run cache (``bed.restart``, ``fill.in``,
``contact.in``), for example ``processed/cache/dem/beds/<key>/``. The script
goes on settling that bed for ``--time`` seconds twice, on one MPI rank:

- ``as saved``: in the order of the restart file;
- ``sorted``: after ``bench_deck_state.SORT_ONCE`` (sorted by position once).

It prints the loop time of each, the speed-up, and the rms speed, mean and
largest sphere height at the end of each. A bed of the fill is stored in the
random order of ``create_atoms random``: the speed-up is that of the sort,
and the difference of the two end states is the disturbance the sort causes
(it hands over, once, the history of every contact whose owner it changes,
``deck.atoms_block``). Run it on an otherwise idle machine (or pause other
runs); the numbers of ``benchmarks/sorted_bed.md`` come from it.
"""

from __future__ import annotations

import argparse
import re
import shutil
import tempfile
from pathlib import Path

from bench_deck import timing  # the same parser of LAMMPS' timing breakdown
from bench_deck_state import SORT_ONCE

from sandcal.dem import engine

DECK = """units           si
atom_style      sphere
atom_modify     map array sort 0 0.0
newton          off
boundary        f f fm
read_restart    {bed}
group           impeller type 2
group           sand type 1
include         contact.in
fix             integrate sand nve/sphere
timestep        ${{dt}}
compute         ke_sand sand ke
variable        vrms equal sqrt(2.0*c_ke_sand/(mass(sand)+1.0e-30))
compute         zs sand reduce ave z
compute         zmax sand reduce max z
thermo_style    custom step time v_vrms c_zs c_zmax
thermo          {every}
{sort}
run             {steps}
"""


def variant(bed: Path, folder: Path, sort: bool, t: float) -> dict:
    folder.mkdir(parents=True)
    fill = (bed / "fill.in").read_text()
    dt = float(re.search(r"^variable\s+dt\s+equal\s+(\S+)", fill, re.M).group(1))
    steps = max(10, round(t / dt))
    header = "\n".join(line for line in fill.splitlines() if line.startswith("variable"))
    shutil.copy2(bed / "contact.in", folder / "contact.in")
    (folder / "in.lmp").write_text(
        header
        + "\n"
        + DECK.format(
            bed=bed / "bed.restart",
            every=max(1, steps // 10),
            steps=steps,
            sort=SORT_ONCE if sort else "",
        )
    )
    done = engine.run_lammps("in.lmp", folder, timeout_s=7200)
    if done.returncode != 0:  # before reading the log: a failed start may leave none
        raise SystemExit(f"LAMMPS failed in {folder}:\n" + "\n".join(done.tail))
    log = (folder / "log.lammps").read_text()
    # the last row of the timed run's thermo table (the last block, before "Loop time")
    block = log[log.rindex("v_vrms") : log.rindex("Loop time")].splitlines()[1:]
    last = block[-1].split()
    t_ = timing(log)
    return {
        "loop_s": t_["loop_s"],
        "atoms": t_["atoms"],
        "steps": steps,
        "vrms": float(last[2]),
        "z_mean": float(last[3]),
        "z_max": float(last[4]),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bed", type=Path)
    ap.add_argument("--time", type=float, default=0.05, help="simulated seconds [s]")
    args = ap.parse_args()
    bed = args.bed.resolve()
    work = Path(tempfile.mkdtemp(prefix="bench_sorted_bed_"))
    rows = {
        name: variant(bed, work / name, name == "sorted", args.time)
        for name in ("as saved", "sorted")
    }
    a, b = rows["as saved"], rows["sorted"]
    print(f"{bed.name}: {a['atoms']} atoms, {a['steps']} steps ({args.time:g} s), 1 MPI rank")
    print("variant    loop [s]  vrms [m/s]  mean z [m]   max z [m]")
    for name, r in rows.items():
        print(f"{name:9s} {r['loop_s']:9.1f}  {r['vrms']:.4g}  {r['z_mean']:.7f}  {r['z_max']:.6f}")
    dz, dmax = (b["z_mean"] - a["z_mean"]) * 1e6, (b["z_max"] - a["z_max"]) * 1e6
    print(
        f"speed-up {a['loop_s'] / b['loop_s']:.2f}; sorted - as saved: mean z {dz:+.2f} um, "
        f"max z {dmax:+.1f} um, vrms {100 * (b['vrms'] / a['vrms'] - 1):+.2f} %"
    )
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
