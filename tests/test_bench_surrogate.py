"""benchmarks/bench_surrogate.py predicts each run only from the runs made
before it (prequentially), and its figures are those of the predictions."""

import math
from pathlib import Path

import numpy as np
import pytest

from _bench import load_bench, unload
from sandcal.calibrate import Settings
from sandcal.calibrate.calibration import search
from sandcal.standin import StandIn, make_targets

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("bench_surrogate.py")
    yield mod
    unload(mod)


@pytest.fixture(scope="module")
def runs():
    sim = StandIn()
    settings = Settings(bulk_density={0.0: 1550.0, 2.0: 1318.0, 4.0: 1290.0}, calibrate_bulk=True)
    st, _ = search(make_targets(sim, seed=3), sim, settings=settings)
    recs = [r for r in st.records() if r.tags]
    t0 = np.datetime64("2026-12-21T00:00:00")
    # pairs of runs 2 s apart (one batch each), the pairs 60 s apart
    created = {
        r.key: t0 + np.timedelta64(60 * (i // 2) + 2 * (i % 2), "s") for i, r in enumerate(recs)
    }
    return recs, created, st.problem, settings


def test_batches_cut_where_more_than_the_gap_passed(bench, runs):
    recs, created, _, _ = runs
    out = bench.batches(recs, created)
    assert [len(b) for b in out[:-1]] == [2] * (len(recs) // 2)
    assert sum(len(b) for b in out) == len(recs)


def test_each_prediction_uses_only_the_runs_made_before_its_batch(bench, runs):
    recs, created, problem, settings = runs
    trained_on = []

    class Recorder(bench.Surrogate):
        def __init__(self, records, friction, guess):
            trained_on.append({r.key for r in records})
            super().__init__(records, friction, guess)

    rows = bench.prequential(recs, created, problem, settings.t_stall_guess, Recorder)
    assert rows and trained_on
    order = bench.batches(recs, created)
    firsts = {min(created[r.key] for r in b) for b in order}
    for keys in trained_on:
        latest = max(created[k] for k in keys)
        # the training set is every run before some batch, and none of it or after
        start = min(t for t in firsts if t > latest)
        assert keys == {r.key for r in recs if created[r.key] < start}


def test_summary_is_the_rms_median_and_max_of_prediction_minus_run(bench):
    rows = [(0.0, 10.0, 300.0, 100.0, 103.0, True), (2.0, 7.5, 400.0, 50.0, 46.0, False)]
    s = bench.summary(rows)
    assert s["all"]["rms"] == pytest.approx(math.sqrt((9 + 16) / 2))
    assert s["all"]["median_abs"] == pytest.approx(3.5)
    assert s["all"]["max_abs"] == pytest.approx(4.0)
    assert s["new bed"]["n"] == 1 and s["new bed"]["rms"] == pytest.approx(3.0)
    assert s["2 %"]["rms"] == pytest.approx(4.0)


def test_ced_anchor_recovers_a_ced_slope_of_its_own_sign_per_mass(bench):
    # anchor rows (w, log-ratio, CED, bulk) whose ratio rises with the CED at one
    # mass and falls at the other: the correction follows each (shrunk by its ridge)
    S = object.__new__(bench.CedAnchors)
    w = np.array([10.0, 20.0, 30.0, 10.0, 20.0, 30.0])
    ced = np.array([0.0, 0.0, 0.0, 20000.0, 20000.0, 20000.0])
    S.anchors = {
        (2.0, 7.5): [(wi, -0.1 * e / 1e4, e, 1300.0) for wi, e in zip(w, ced, strict=True)],
        (2.0, 12.5): [(wi, 0.2 * e / 1e4, e, 1300.0) for wi, e in zip(w, ced, strict=True)],
    }
    for mass, slope in ((7.5, -0.1), (12.5, 0.2)):
        lo = S._corr(2.0, mass, ced=0.0)[0]
        hi = S._corr(2.0, mass, ced=20000.0)[0]
        # least squares with ridge 1 on 6 runs at x = 0 and 2 (sum dx^2 = 6): 6 / 7 of it
        assert (hi - lo) / 2.0 == pytest.approx(slope * 6.0 / 7.0, rel=1e-9)
    assert S._corr(4.0, 99.0) == (0.0, 0.0, 0.0, 0.0, 0.0)  # no anchor: no correction
