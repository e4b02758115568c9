"""Benchmark of `sandcal ingest`: readings per second and peak memory.

    .venv/bin/python benchmarks/bench_ingest.py            # >= 2 million readings, 200 sessions
    .venv/bin/python benchmarks/bench_ingest.py --quick    # 10x smaller

A synthetic campaign (sandcal.synth.generic_design: 100 moisture contents x 2
runs = 200 sessions, 20 masses, 100 pressures, 5 repeats) is written to a
temporary folder; then the same function `sandcal ingest` calls
(sandcal.ingest.ingest_folder) reads it and writes experiments.nc. The time
covers everything ingest does: hashing, parsing, checking, assigning and
writing. Peak memory is measured in a second, separate ingest with tracemalloc
(Python and numpy allocations), and as the process's peak resident size.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10x smaller campaign")
    ap.add_argument("--moistures", type=int, default=100)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--masses", type=int, default=20)
    ap.add_argument("--pressures", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=3, help="timed warm runs (median reported)")
    ap.add_argument("--keep", default=None, help="write the campaign here and keep it")
    args = ap.parse_args(argv)
    if args.quick:
        args.moistures //= 10

    from sandcal import synth
    from sandcal.ingest import ingest_folder
    from sandcal.io.rawlogs import write_campaign

    moist = np.round(np.arange(args.moistures) * 0.1, 1)
    masses = np.arange(args.masses) * 1.25
    pressures = np.arange(args.pressures) * 10.0
    design = synth.generic_design(moist, masses)
    t0 = time.perf_counter()
    camp = synth.campaign(
        design,
        runs=range(1, args.runs + 1),
        pressures=pressures,
        repeats=args.repeats,
        seed=1,
        odd_repeat_rate=0.0,
    )
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    raw = work / "raw"
    write_campaign(
        raw, camp.sessions, synth.readme_text(1, "benchmarks/bench_ingest.py"), force=True
    )
    n = camp.n_readings
    del camp
    print(
        f"campaign: {n} readings in {args.moistures * args.runs} sessions "
        f"(synth {time.perf_counter() - t0:.1f} s) in {raw}"
    )

    # warm the page cache once, as a second ingest of the same folder would find it
    for f in raw.rglob("*.csv"):
        f.read_bytes()

    dest = work / "processed" / "experiments.nc"
    # a first, cold ingest (imports on first use, page cache) and then timed warm ones
    t0 = time.perf_counter()
    s = ingest_folder(raw, dest, show_progress=False)
    cold = time.perf_counter() - t0
    assert s.readings == n, (s.readings, n)
    times, cpu = [], []
    load_before = os.getloadavg()[0]
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        ingest_folder(raw, dest, show_progress=False)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    dt = float(np.median(times))
    dense_mb = np.prod(s.shape) * 16 / 1e6  # rpm float64 + reading_time int64

    tracemalloc.start()
    ingest_folder(raw, work / "processed" / "experiments2.nc", show_progress=False)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux

    warm = ", ".join(f"{t:.2f}" for t in times)
    print(f"ingest: {n} readings; cold run {cold:.2f} s, warm runs {warm} s")
    print(f"ingest speed (median of warm runs): {n / dt:,.0f} readings/s")
    print(f"best warm run: {n / min(times):,.0f}; cold run: {n / cold:,.0f} (per second)")
    print(
        f"CPU time per reading: {np.median(cpu) / n * 1e6:.2f} us (all threads; "
        f"{os.cpu_count()} CPUs, load average {load_before:.1f} before the timed runs)"
    )
    print(f"dense arrays (rpm + reading_time, dims {s.shape}): {dense_mb:.1f} MB")
    print(f"peak memory (tracemalloc, during ingest): {peak / 1e6:.1f} MB")
    print(f"process peak resident size (whole benchmark, incl. synth): {rss:.0f} MiB")
    if not args.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
