"""The surrogate honours the runs that stalled: the stall memory and the
breakaway factor, against their definitions, and a calibration on a stand-in
whose bed, like a DEM bed, takes more torque to start than to keep flowing."""

import math

import pytest

from sandcal.calibrate import Settings, calibrate
from sandcal.calibrate.runner import Record
from sandcal.calibrate.surrogate import BULK_STEP, RHO_REF, Surrogate, stalled_runs
from sandcal.seam import SimParams
from sandcal.standin import DEFAULT_TRUTH, StandIn, make_targets


def record(sim, mass, t_stall, ced=0.0, bulk=1550.0, period=0.2, replicate_of="", moisture=0.0):
    p = SimParams(mass, ced, period, t_stall, bulk_density=bulk)
    return Record(
        f"k{mass}-{t_stall}-{ced}-{bulk}-{replicate_of}",
        p,
        sim(p),
        False,
        "test",
        {(moisture, mass, 400.0)},
        replicate_of=replicate_of,
    )


def test_stall_limit_is_the_strongest_stall_on_a_bed_that_resists_no_more():
    sim = StandIn(breakaway=2.0)
    # 12.5 kg of dry sand needs 2 x 4.42 N m to start: stalled at 6 and 8 N m
    stalled = [record(sim, 12.5, 6.0), record(sim, 12.5, 8.0)]
    turned = [record(sim, 10.0, 8.0), record(sim, 12.5, 10.0)]
    assert [r.result.rpm for r in stalled] == [0.0, 0.0]
    assert all(r.result.rpm > 0 for r in turned)
    s = Surrogate(stalled + turned, {None: sim.friction}, 3.0)
    assert s.stalls == [(12.5, 0.0, 1550.0, 6.0), (12.5, 0.0, 1550.0, 8.0)]
    assert s.stall_limit(12.5, 0.0, 1550.0) == 8.0
    # a bed that resists at least as much: more sand, more cohesion, looser
    assert s.stall_limit(15.0, 0.0, 1550.0) == 8.0
    assert s.stall_limit(12.5, 5000.0, 1550.0) == 8.0
    assert s.stall_limit(12.5, 0.0, 1300.0) == 8.0
    assert s.stall_limit(12.5, 0.0, 1550.0 + 0.49 * BULK_STEP) == 8.0  # the runs' rounding
    # one that may resist less tells nothing
    assert s.stall_limit(10.0, 0.0, 1550.0) == 0.0
    assert s.stall_limit(12.5, 0.0, 1550.0 + BULK_STEP) == 0.0
    # ... and the prediction follows: no weaker motor turns that bed
    for t in (5.0, 8.0):
        assert s.rpm(0.0, 12.5, 0.0, 0.2, t, 400.0, 1550.0) == 0.0
    assert s.rpm(0.0, 12.5, 0.0, 0.2, 10.0, 400.0, 1550.0) > 0.0


def test_stall_memory_ignores_replicates_and_counts_the_default_bulk_as_the_reference():
    sim = StandIn(breakaway=2.0)
    recs = [
        record(sim, 12.5, 8.0, replicate_of="other"),  # another bed seed
        record(sim, 15.0, 8.0, bulk=0.0),  # the simulator's default bed
        record(sim, 10.0, 8.0),  # turned
    ]
    assert stalled_runs(recs) == [(15.0, 0.0, RHO_REF, 8.0)]


def test_breakaway_factor_stalls_every_stall_and_starts_every_run_that_turned():
    """kappa = max(1, max over stalls of T_stall/T_s(0)), capped below by the
    runs that turned (T_stall/T_s(0) of each): its definition, and the
    predictions it gives the runs themselves."""
    sim = StandIn(breakaway=2.0)
    recs = [
        record(sim, 12.5, 6.0),
        record(sim, 12.5, 8.0),
        record(sim, 10.0, 8.0),
        record(sim, 12.5, 10.0),
        record(sim, 10.0, 6.0),
    ]
    s = Surrogate(recs, {None: sim.friction}, 3.0)

    def ratio(r):
        return r.params.t_stall / s.torque0(0.0, r.params.mass, 0.0, 1550.0)

    need = max([1.0] + [ratio(r) for r in recs if r.result.rpm == 0])
    cap = min(ratio(r) for r in recs if r.result.rpm > 0)
    assert need > 1.0  # the flowing beds' torque alone would not stall them
    assert s.breakaway == pytest.approx(max(1.0, min(need, cap * (1 - 1e-6))))
    for r in recs:  # every run's stall or start is reproduced
        pred = s.rpm(0.0, r.params.mass, 0.0, r.params.period, r.params.t_stall, 400.0, 1550.0)
        assert (pred == 0.0) == (r.result.rpm == 0.0), r.params
    # without stalls the factor is 1: the fitted torque alone
    assert (
        Surrogate([r for r in recs if r.result.rpm > 0], {None: sim.friction}, 3.0).breakaway == 1
    )


#: a bed that takes twice its static torque to start from rest: at the true
#: drive 12.5 kg of dry sand stalls at 300 and 400 kPa and turns at 500
SIM = StandIn(breakaway=2.0)


@pytest.fixture(scope="module")
def targets():
    return make_targets(SIM, DEFAULT_TRUTH, seed=0)


def _z(ds, truth):
    out = []
    for p, t in DEFAULT_TRUTH.t_stall.items():
        row = ds.sel(point=p)
        out.append(abs(float(row.t_stall) - t) / float(row.t_stall_se))
    for m in (2.0, 4.0):
        row = ds.sel(moisture=m)
        out.append(abs(float(row.ced) - truth.ced[m]) / float(row.ced_se))
    return out


@pytest.mark.slow
def test_a_bed_that_must_be_broken_is_calibrated(targets):
    ds = calibrate(targets, SIM, settings=Settings())
    z = _z(ds, DEFAULT_TRUTH)
    assert all(math.isfinite(v) for v in z), z
    assert max(z) < 3.0, z
    assert float(ds.attrs["max_abs_difference"]) < 3 * 6.0 + 3 * 3.0  # target + run noise
    assert float(ds.attrs["rms_difference"]) < 10.0


@pytest.mark.slow
def test_without_the_stall_memory_the_search_settles_where_its_runs_stalled(targets, monkeypatch):
    """The surrogate before the memory: the fitted torque of flowing beds alone.
    It predicts that 12.5 kg turns at drives where the runs there stalled, and
    the calibration lands many standard errors off with a poor fit."""
    monkeypatch.setattr(Surrogate, "stall_limit", lambda self, *a: 0.0)
    monkeypatch.setattr(Surrogate, "_breakaway", lambda self, rows: 1.0)
    ds = calibrate(targets, SIM, settings=Settings())
    assert max(_z(ds, DEFAULT_TRUTH)) > 5.0
    assert float(ds.attrs["rms_difference"]) > 20.0
