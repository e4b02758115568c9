"""benchmarks/run.py reads each benchmark's figures from what the script prints."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from _bench import load_bench, unload

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run():
    mod = load_bench("run.py", "bench_run")
    yield mod
    unload(mod)


INGEST_OUT = """\
synth: 200 sessions written in 12.3 s
ingest: 2000000 readings; cold run 1.61 s, warm runs [1.4, 1.38, 1.45] s
ingest speed (median of warm runs): 1,428,571 readings/s
best warm run: 1,449,275; cold run: 1,242,236 (per second)
CPU time per reading: 0.95 us (all threads; 2 CPUs, load average 1.2 before the timed runs)
dense arrays (rpm + reading_time, dims (100, 20, 100, 2, 5)): 32.0 MB
peak memory (tracemalloc, during ingest): 11.5 MB
process peak resident size (whole benchmark, incl. synth): 410 MiB
"""

DEM_OUT = """\
# DEM benchmark, 10 kg, CED 5000 J/m^3, LAMMPS 22 Jul 2025 - Update 4
fast run: 4321 atoms, 20000 steps (0.4 s simulated)
sandcal wall time: 10.40 s; bare lmp wall time: 10.10 s; python-side cost per run 0.21 s
overhead ratio sandcal/bare lmp: 1.030 x (goal <= 1.05)
1 rank: 8,556,436 atom-steps/s
2 ranks: 15,012,345 atom-steps/s (speed-up 1.75)
preset fast: 25.3 s wall per simulated second (measured, 1 rank)
preset smoke: 1.2 s wall per simulated second (measured, 800 atoms)
preset report: 9123 s wall per simulated second (extrapolated from the fast preset's ...)
"""

CAL_OUT = """\
seed  runs  wall[s]  RMS[rpm]  max|z| period  T_stall  CED
   0    36     0.42      19.1     1.2      0.9  1.1
stand-in: runs 36-39 (mean 37.2, goal <= 40), wall 0.45 s per calibration
DEM runs: 38 new, 0 from the cache, 38 used; noise 3.7 rpm, tolerance 10.4 rpm
LAMMPS fast: exit 0, wall 1500 s, folder /tmp/x
"""


def values(run, name, output):
    bench = next(b for b in run.BENCHES if b.name == name)
    return {f.name: f.find(output) for f in bench.figures}


def test_ingest_figures(run):
    v = values(run, "ingest", INGEST_OUT)
    assert v["ingest"] == 1_428_571
    assert v["ingest, best warm run"] == 1_449_275
    assert v["ingest, CPU time per reading (all threads)"] == 0.95
    assert v["ingest, peak memory (tracemalloc)"] == 11.5
    assert v["ingest, size of the dense arrays"] == 32.0


def test_dem_figures(run):
    v = values(run, "dem", DEM_OUT)
    assert v["overhead vs bare `lmp`"] == 1.030
    assert v["atom-steps/s, 1 MPI rank"] == 8_556_436
    assert v["atom-steps/s, 2 MPI ranks"] == 15_012_345
    assert v["`fast` preset, 10 kg: wall time per simulated second"] == 25.3
    assert v["`report` preset, 10 kg: wall time per simulated second (extrapolated)"] == 9123


def test_calibrate_figures_wall_time_in_minutes(run):
    v = values(run, "calibrate", CAL_OUT)
    assert v["DEM runs per calibration (stand-in, worst of the seeds)"] == 39
    assert v["DEM runs per calibration (LAMMPS, `fast` preset)"] == 38
    assert v["fast calibration, wall time"] == pytest.approx(25.0)


@pytest.mark.parametrize(
    "text, suffix, value", [("1,234.5", "", 1234.5), ("2.5", "M", 2.5e6), ("120", "k", 1.2e5)]
)
def test_parse_number(run, text, suffix, value):
    assert run.parse_number(text, suffix) == value


def test_table_marks_goals_met_and_missed(run, tmp_path):
    bench = next(b for b in run.BENCHES if b.name == "ingest")
    ok = run.Outcome(bench, "ok", INGEST_OUT, 3.0, values(run, "ingest", INGEST_OUT))
    slow = INGEST_OUT.replace("1,428,571 readings/s", "900,000 readings/s")
    bad = run.Outcome(bench, "ok", slow, 3.0, values(run, "ingest", slow))
    assert run.rows([ok])[0] == ("ingest", "1,428,571 readings/s", "≥ 1 M readings/s", "yes")
    assert run.rows([bad])[0][3] == "**no**"
    missing = run.Outcome(bench, "missing")
    assert run.rows([missing])[0][1] == "not run (no script)"
    ok.when = "2026-12-13 02:30"
    md = run.results_md([ok])
    assert "| ingest | 1,428,571 readings/s | ≥ 1 M readings/s | yes |" in md
    assert "Measured 2026-12-13 02:30 UTC" in md
    assert "CPU count" in md and "Python" in md
    assert "shared with other work" in md


def test_update_keeps_the_other_benchmarks(run, tmp_path):
    ingest = next(b for b in run.BENCHES if b.name == "ingest")
    dem = next(b for b in run.BENCHES if b.name == "dem")
    store = tmp_path / "RESULTS.json"
    first = run.Outcome(ingest, "ok", INGEST_OUT, 3.0, values(run, "ingest", INGEST_OUT))
    run.save_outcomes([first], store)
    back = run.load_outcomes(store)
    assert back["ingest"].values == first.values and back["ingest"].output == INGEST_OUT
    second = run.Outcome(dem, "ok", DEM_OUT, 9.0, values(run, "dem", DEM_OUT))
    back.update({"dem": second})
    md = run.results_md(list(back.values()))
    assert "| ingest | 1,428,571 readings/s" in md
    assert "| overhead vs bare `lmp` | 1.030 × | ≤ 1.05× | yes |" in md


def test_stages_figures_are_read(run):
    out = (
        "three cold runs: 13.7 s wall, 1.62 s simulated\n"
        "one 3-stage run: 11.2 s wall, 1.46 s simulated\n"
        "speed-up of the staged run: 1.23 x\n"
    )
    got = values(run, "stages", out)
    assert sorted(got.values()) == [1.23, 11.2]


def test_rewrite_keeps_the_machine_the_results_were_measured_on(run, tmp_path):
    """``--rewrite`` (a new note, nothing run) writes the machine of the
    measurement, not the one it runs on: from RESULTS.json's ``_machine``, or,
    for a store written before it kept one, from the old RESULTS.md."""
    ingest = next(b for b in run.BENCHES if b.name == "ingest")
    first = run.Outcome(ingest, "ok", INGEST_OUT, 3.0, values(run, "ingest", INGEST_OUT))
    then = {"CPU": "Imaginary 9000", "CPU count": "2 (usable by this process: 2)"}
    store, md = tmp_path / "RESULTS.json", tmp_path / "RESULTS.md"
    run.save_outcomes([first], store, mach=then)
    assert run.main(["--rewrite", "--output", str(md), "--note", "a new note"]) == 0
    text = md.read_text()
    assert "- CPU: Imaginary 9000" in text and "a new note" in text
    # a store without the machine: the old RESULTS.md's list is kept
    data = json.loads(store.read_text())
    del data[run.MACHINE_KEY]
    store.write_text(json.dumps(data))
    assert run.load_machine(store, md) == then
    assert run.main(["--rewrite", "--output", str(md), "--note", "again"]) == 0
    assert "- CPU: Imaginary 9000" in md.read_text()
    assert run.load_outcomes(store).keys() == {"ingest"}
