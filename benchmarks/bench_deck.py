"""Deck tuning of the LAMMPS impeller model: neighbour skin and a frozen deep bed.

    .venv/bin/python benchmarks/bench_deck.py                       # fast, 10 kg, 0.3 s per variant
    .venv/bin/python benchmarks/bench_deck.py --preset r3mm --t-run 0.1
    .venv/bin/python benchmarks/bench_deck.py --variants skin=0.5,skin=0.8,freeze=0.012

Each variant runs the same bed (same seed, same drive: the 400 kPa drive of
the fast calibration) for a fixed simulated time with the steady-state rule
off, one after the other on one MPI rank, and the script prints LAMMPS' own
timing: loop time, the Pair / Neigh / Modify shares, neighbour-list builds,
atom-steps per second, and the ratio to the first variant. The rounds are
repeated ``--repeat`` times and the best loop time of each variant is kept,
because the machine's cores are shared.

A variant is ``skin=F`` (``numerics.skin_factor``, skin as a fraction of the
sand radius) or ``freeze=D`` (``numerics.freeze_depth`` [m]), or both joined
with ``+``: ``skin=0.8+freeze=0.012``.
"""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

from _settings import drive  # benchmarks/

from sandcal.dem import Simulator
from sandcal.seam import SimParams

KEYS = {"skin": "skin_factor", "freeze": "freeze_depth"}


def variant_config(text: str, t_run: float) -> dict:
    num = {}
    for part in text.split("+"):
        k, v = part.split("=")
        num[KEYS[k]] = float(v)
    return {"numerics": num, "steady": {"t_max": t_run, "t_discard": 100.0}}


def timing(log: str) -> dict:
    """LAMMPS' timing breakdown of the last run in *log*."""
    out = {}
    loop = re.findall(
        r"^Loop time of (\S+) on (\d+) procs for (\d+) steps with (\d+) atoms", log, re.M
    )
    t, _, steps, atoms = loop[-1]
    out.update(loop_s=float(t), steps=int(steps), atoms=int(atoms))
    for sec in ("Pair", "Neigh", "Comm", "Modify", "Output", "Other"):
        m = re.findall(rf"^{sec}\s*\|.*\|\s*(\S+)\s*$", log, re.M)
        if m:
            out[sec.lower() + "_pct"] = float(m[-1])
    m = re.findall(r"^Neighbor list builds = (\d+)", log, re.M)
    out["builds"] = int(m[-1]) if m else -1
    m = re.findall(r"^Total # of neighbors = (\d+)", log, re.M)
    out["neighbors"] = int(m[-1]) if m else -1
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--mass", type=float, default=10.0)
    ap.add_argument("--t-run", type=float, default=0.3, help="simulated time per variant [s]")
    ap.add_argument("--variants", default="skin=0.5,skin=0.8,skin=1.0,skin=0.5+freeze=0.012")
    ap.add_argument("--drive", default="0.1903,2.587")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--workdir", default=None)
    args = ap.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_deck_"))
    period, t_stall = drive(args.drive)
    p = SimParams(args.mass, 0.0, period, t_stall, seed=1, bulk_density=1550.0)
    variants = args.variants.split(",")
    best: dict[str, dict] = {}
    for rep in range(args.repeat):
        for v in variants:
            sim = Simulator(
                args.preset,
                config=variant_config(v, args.t_run),
                workdir=work / v.replace("=", "").replace("+", "_"),
                bed_cache=work / "beds",
            )
            res = sim(p)
            if not res.ok:
                print(f"{v}: FAILED {res.reason}")
                continue
            t = timing((Path(res.workdir) / "log.lammps").read_text())
            t["rpm"] = res.rpm
            if v not in best or t["loop_s"] < best[v]["loop_s"]:
                best[v] = t
            print(
                f"round {rep + 1} {v:24s} loop {t['loop_s']:7.1f} s, rpm(t_end) {res.rpm:6.1f}",
                flush=True,
            )
    base = best[variants[0]]["loop_s"] if variants[0] in best else float("nan")
    print(f"\n{args.preset}, {args.mass:g} kg, {args.t_run:g} s simulated, best of {args.repeat}:")
    print(
        "variant                  loop [s]  ratio  Pair%  Neigh%  Modify%  builds  "
        "steps/build  atom-steps/s"
    )
    for v in variants:
        if v not in best:
            continue
        t = best[v]
        rate = t["atoms"] * t["steps"] / t["loop_s"]
        print(
            f"{v:24s} {t['loop_s']:8.1f}  {t['loop_s'] / base:5.2f}  {t.get('pair_pct', 0):5.1f}  "
            f"{t.get('neigh_pct', 0):6.1f}  {t.get('modify_pct', 0):7.1f}  {t['builds']:6d}  "
            f"{t['steps'] / max(1, t['builds']):11.1f}  {rate:12.3g}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
