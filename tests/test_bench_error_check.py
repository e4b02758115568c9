"""The error check's bootstrap and its truth (a stand-in calibration, no LAMMPS)."""

import math

import pytest

from _bench import load_bench, unload
from sandcal.calibrate.calibration import search
from sandcal.standin import StandIn, make_targets


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("bench_error_check.py")
    yield mod
    unload(mod)


@pytest.fixture(scope="module")
def state():
    sim = StandIn()
    st, _wall = search(make_targets(sim, seed=0), sim)
    return st


def test_truth_theta_flattens_to_every_calibrated_parameter(bench):
    ssc = load_bench("bench_self_consistency.py")
    try:
        truth = ssc.study_truth({2.0: 12000.0, 4.0: 21000.0}, bulk_factor=0.88)
    finally:
        unload(ssc)
    flat = bench.flat(bench.truth_theta(truth))
    assert flat[("ced", 2.0)] == 12000.0 and flat[("ced", 4.0)] == 21000.0
    assert ("ced", 0.0) not in flat  # fixed at 0, not a parameter
    assert flat[("bulk", 2.0)] == truth.bulk_density[2.0]  # the campaign's, 0.88 of the table
    assert ("bulk", 0.0) not in flat
    assert {k for k in flat if k[0] in ("t_stall", "period")} == {
        (n, p) for n in ("t_stall", "period") for p in truth.t_stall
    }


def test_bootstrap_spread_grows_with_the_surrogate_error(bench, state):
    # the same draws, scaled: a larger error on every point with sand must spread the
    # CEDs (which only points with sand inform) more; the periods stay near the
    # baselines' errors
    quiet = bench.bootstrap(state, draws=12, surrogate_rpm=0.0)
    loud = bench.bootstrap(state, draws=12, surrogate_rpm=40.0)
    assert set(quiet) == set(bench.flat(state.theta))
    assert all(math.isfinite(v) and v >= 0 for v in quiet.values())
    for k in quiet:
        if k[0] == "ced":
            assert loud[k] > 2 * quiet[k] > 0


def test_bootstrap_takes_the_surrogate_error_per_moisture(bench, state):
    # an error at one moisture only: its CED spreads, every other parameter gets the
    # same draws as without it (the stages share only the drive, which the dry and
    # no-sand points set)
    moist = sorted(k[1] for k in bench.flat(state.theta) if k[0] == "ced")
    assert len(moist) >= 2
    quiet = bench.bootstrap(state, draws=12, surrogate_rpm=0.0)
    one = bench.bootstrap(state, draws=12, surrogate_rpm={moist[0]: 40.0})
    assert one[("ced", moist[0])] > 2 * quiet[("ced", moist[0])]
    for k in quiet:
        if k != ("ced", moist[0]):
            assert one[k] == pytest.approx(quiet[k], rel=1e-9, abs=1e-12)
