"""Deck variants timed from a finished run's end state (a bed in steady flow).

    .venv/bin/python benchmarks/bench_deck_state.py RUNDIR --steps 1000
    .venv/bin/python benchmarks/bench_deck_state.py RUNDIR --variants bin+table,multi+table,multi

RUNDIR is a finished sandcal run folder (``run.in``, ``stage.in`` and
``end.restart``), for example one under ``processed/cache/dem/runs/``. Each
variant reruns its deck from ``end.restart`` for ``--steps`` steps on one MPI
rank, so the paddle is already turning in stirred sand, as in the steady part
of a run (a run from rest spends its first steps digging in, with fewer
neighbour-list builds). The variants, joined with ``+``:

- ``bin`` / ``multi``: the neighbour style (``numerics.neighbor``);
- ``table``: the SJKR2 cohesion table in (``pair_style hybrid/scaled``), as
  every deck had it before the dry decks lost it; without ``table``: plain
  ``pair_style granular`` (a dry deck);
- ``stable``: stable contacts (``newton off``, no atom sorting,
  ``numerics.stable_contacts``); without it ``newton on`` and sorting, as
  before;
- ``dt2``: twice the run's time step (half the steps, so the same simulated
  time);
- ``skin=F``: the neighbour skin as a fraction of the sand radius;
- ``sorted``: the atoms sorted by position once, before the timed run
  (``SORT_ONCE``). The fill makes its spheres with ``create_atoms random``,
  and with stable contacts LAMMPS never sorts them, so a bed holds them in
  random order and the pair loop reads its neighbours from scattered
  addresses (``benchmarks/sorted_bed.md``).

``--state FILE`` starts every variant from another restart file, for example
a settled ``bed.restart`` (the paddle then starts from rest).

The script prints LAMMPS' loop time, the Pair / Neigh / Modify shares and the
neighbour-list builds, and the wall time per simulated second against the
first variant. Run it on an otherwise idle machine; the numbers of
``docs/model.md`` ("A lighter bed and the deck's tuning") come from it.
"""

from __future__ import annotations

import argparse
import re
import shutil
import tempfile
from pathlib import Path

from bench_deck import timing  # the same parser of LAMMPS' timing breakdown

from sandcal.dem import config as cf
from sandcal.dem import deck, engine

# The fill's sort (``fill.sort_bed``), here on any saved state: a sort changes
# which sphere of a touching pair has the lower index, so it hands the history
# of those contacts over once (the rolling spring reversed, ``deck.atoms_block``).
SORT_ONCE = deck.sort_once_block(True) + "\n"


def prepare(
    run: Path, folder: Path, variant: str, steps: int, radius: float, state: Path | None = None
) -> None:
    parts = variant.split("+")
    skin = next((float(p.split("=")[1]) for p in parts if p.startswith("skin=")), None)
    folder.mkdir(parents=True)
    for f in run.iterdir():  # the run's other inputs (impeller.rigid, precision.in, ...)
        if f.suffix in (".in", ".rigid", ".table") and f.is_file():
            shutil.copy2(f, folder / f.name)
    neighbor = "bin" if "bin" in parts else "multi"
    (folder / "contact.in").write_text(deck.contact_deck(radius, "table" in parts, neighbor))
    (folder / "cohesion.table").write_text(deck.cohesion_table(1.0, radius, radius))
    stage = (run / "stage.in").read_text()
    (folder / "stage.in").write_text(re.sub(r"^write_restart.*$", "", stage, flags=re.M))
    text = (run / "run.in").read_text()
    dt = float(re.search(r"^variable\s+dt\s+equal\s+(\S+)", text, re.M).group(1))
    sub = {
        "bed_file": f"variable        bed_file     string {state or run / 'end.restart'}",
        "n_max": f"variable        n_max     equal {steps // 2 if 'dt2' in parts else steps}",
    }
    if "dt2" in parts:
        sub["dt"] = f"variable        dt           equal {2 * dt:.10g}"
    if skin is not None:
        sub["skin"] = f"variable        skin         equal {skin * radius:.10g}"
    for name, line in sub.items():
        text = re.sub(rf"^variable\s+{name}\s.*$", line, text, flags=re.M)
    text = re.sub(r"^write_dump.*$", "", text, flags=re.M)
    atoms = deck.atoms_block("stable" in parts)
    text = re.sub(r"^atom_modify.*$(\nnewton\s+off)?", lambda _: atoms, text, count=1, flags=re.M)
    if "sorted" in parts:
        text = re.sub(
            r"^(include\s+\$\{contact_file\}.*)$",
            lambda m: m.group(1) + "\n" + SORT_ONCE,
            text,
            count=1,
            flags=re.M,
        )
    (folder / "run.in").write_text(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument(
        "--variants",
        default="bin+table,multi+table,multi+table+stable,bin,multi,multi+stable,multi+stable+dt2",
    )
    ap.add_argument("--preset", default="r3mm", help="the run's preset (for the sand radius)")
    ap.add_argument(
        "--state", type=Path, help="restart file to start from (default RUN/end.restart)"
    )
    args = ap.parse_args()
    run = args.run.resolve()
    radius = cf.resolve(args.preset)["sand"]["radius"]
    work = Path(tempfile.mkdtemp(prefix="bench_deck_state_"))
    rows = {}
    for i, v in enumerate(args.variants.split(",")):  # a variant may repeat (noise)
        folder = work / f"{i}_{v.replace('+', '_').replace('=', '')}"
        prepare(run, folder, v, args.steps, radius, args.state and args.state.resolve())
        done = engine.run_lammps("run.in", folder, timeout_s=7200)
        if done.returncode != 0:
            raise SystemExit(f"{v}: LAMMPS failed in {folder}:\n" + "\n".join(done.tail))
        t = timing((folder / "log.lammps").read_text())
        dt_factor = 2.0 if "dt2" in v.split("+") else 1.0
        t["per_step_equiv"] = t["loop_s"] / (t["steps"] * dt_factor)
        rows[v if v not in rows else f"{v} ({i + 1})"] = t
        print(f"{v:18s} loop {t['loop_s']:7.1f} s for {t['steps']} steps", flush=True)
    base = next(iter(rows.values()))["per_step_equiv"]
    atoms = next(iter(rows.values()))["atoms"]
    print(f"\n{run.name}: {atoms} atoms, {args.steps} steps of the run's time step, 1 MPI rank")
    print("variant            loop [s]  Pair%  Neigh%  Modify%  builds  speed-up (same sim. time)")
    for v, t in rows.items():
        print(
            f"{v:18s} {t['loop_s']:8.1f}  {t['pair_pct']:5.1f}  {t['neigh_pct']:6.1f}  "
            f"{t['modify_pct']:7.1f}  "
            f"{t['builds']:6d}  {base / t['per_step_equiv']:5.2f}"
        )
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
