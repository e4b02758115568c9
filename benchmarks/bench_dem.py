"""Benchmark of the LAMMPS impeller model.

    .venv/bin/python benchmarks/bench_dem.py            # fast + smoke at 10 kg, report extrapolated
    .venv/bin/python benchmarks/bench_dem.py --quick    # shorter runs
    .venv/bin/python benchmarks/bench_dem.py --report   # also a short measured report-preset run

Prints
- the overhead of sandcal over bare ``lmp``: the same rendered deck (fast
  preset, 10 kg, fixed length, bed already filled) run once through
  ``sandcal.dem.Simulator`` (rendering, streaming, progress parsing, netCDF,
  steady-state analysis) and once as ``mpirun -np 1 lmp -in run.in`` by hand;
- atom-steps per second at 1 and 2 MPI ranks (bare lmp, same deck);
- wall time per simulated second for each preset at 10 kg.

The machine's cores are shared with other work, so timings are noisy: each
timing is the best of a few repeats.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from sandcal.dem import Simulator, engine
from sandcal.dem import config as cf
from sandcal.seam import SimParams

MASS = 10.0


def fixed_length(preset: str, t_run: float, workdir: Path, ranks: int = 1) -> Simulator:
    """A simulator whose runs last exactly *t_run* (the steady rule never fires)."""
    cfg = {"steady": {"t_max": t_run, "t_discard": 100.0}}
    return Simulator(preset, config=cfg, workdir=workdir, mpi_ranks=ranks)


def bare(rundir: Path, ranks: int) -> tuple[float, int, float]:
    """Run the saved deck by hand; returns (wall s, steps, LAMMPS loop time s)."""
    work = Path(tempfile.mkdtemp(prefix="bare-", dir=rundir.parent))
    for name in ("run.in", "contact.in", "cohesion.table"):
        if (rundir / name).exists():
            shutil.copy(rundir / name, work / name)
    cmd = engine.command("run.in", ranks, "log.lammps")
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=work, env=engine.lammps_env(), check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    log = (work / "log.lammps").read_text()
    loop = [ln for ln in log.splitlines() if ln.startswith("Loop time of")][-1].split()
    shutil.rmtree(work)
    return wall, int(loop[8]), float(loop[3])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--report", action="store_true", help="measure a short report-preset run")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    t_run = 0.15 if args.quick else 0.4
    root = Path(tempfile.mkdtemp(prefix="bench-dem-"))
    p = SimParams(mass=MASS, ced=5000.0, period=0.2, t_stall=4.0, seed=1)

    print(f"# DEM benchmark, {MASS:g} kg, CED {p.ced:g} J/m^3, LAMMPS {engine.lammps_version()}")
    print("# the 2 cores are shared with other work: timings are noisy (best of repeats)")

    # --- overhead: sandcal vs bare lmp on the same deck ----------------------
    sim = fixed_length("fast", t_run, root)
    sim.ensure_bed(p)  # fill outside the timing
    res = sim(p)
    if not res.ok:
        print(f"run failed: {res.reason}")
        return 1
    rundir = Path(res.workdir)
    t_run = res.extra["t_end"]
    runs, bare1 = [res], []
    for i in range(args.repeats):  # interleaved, so that load changes hit both
        bare1.append(bare(rundir, 1))
        if i:
            runs.append(sim(p))
    t_sandcal = min(r.wall_s for r in runs)
    t_bare = min(b[0] for b in bare1)
    py_cost = min(r.wall_s - r.extra["lammps_wall_s"] for r in runs)
    n_atoms = res.n_atoms
    print(f"fast run: {n_atoms} atoms, {res.n_steps} steps ({t_run:g} s simulated)")
    print(
        f"sandcal wall time: {t_sandcal:.2f} s; bare lmp wall time: {t_bare:.2f} s; "
        f"python-side cost per run {py_cost:.2f} s"
    )
    print(f"overhead ratio sandcal/bare lmp: {t_sandcal / t_bare:.3f} x (goal <= 1.05)")

    # --- throughput at 1 and 2 ranks -------------------------------------------
    rate1 = max(n_atoms * s / loop for _, s, loop in bare1)
    bare2 = [bare(rundir, 2) for _ in range(args.repeats)]
    rate2 = max(n_atoms * s / loop for _, s, loop in bare2)
    print(f"1 rank: {rate1:,.0f} atom-steps/s")
    print(f"2 ranks: {rate2:,.0f} atom-steps/s (speed-up {rate2 / rate1:.2f})")

    # --- wall time per simulated second, per preset ------------------------------
    steps_s = res.n_steps / t_run
    fast_wall = t_bare / t_run
    print(f"preset fast: {fast_wall:.1f} s wall per simulated second (measured, 1 rank)")
    smoke = fixed_length("smoke", t_run, root)
    smoke.ensure_bed(p)
    rs = smoke(p)
    per_s = rs.extra["lammps_wall_s"] / rs.extra["t_end"]
    print(f"preset smoke: {per_s:.1f} s wall per simulated second (measured, {rs.n_atoms} atoms)")
    rep = cf.resolve("r3mm")
    n_rep = cf.n_particles(MASS, rep) + len(cf.impeller_spheres(rep))
    dt_rep, _ = cf.timestep(rep)
    est = n_rep / dt_rep / rate1
    print(
        f"preset report: {est:.0f} s wall per simulated second (extrapolated from the fast "
        f"preset's atom-steps/s: {n_rep} atoms, dt {dt_rep:.3g} s; not measured)"
    )
    if args.report:
        r = fixed_length("r3mm", 0.01, root)
        t0 = time.perf_counter()
        rr = r(p)
        print(
            f"report preset measured: fill + 0.01 s run took {time.perf_counter() - t0:.0f} s; "
            f"run part {rr.extra.get('lammps_wall_s', float('nan')) / 0.01:.0f} s wall per "
            "simulated second"
        )
    print(f"(fast preset: {steps_s:,.0f} steps per simulated second)")
    shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
