"""The synthetic campaign made by a simulator itself (sandcal.synth.dem_targets),
driven by the analytic stand-in."""

import math

import numpy as np
import pytest
import xarray as xr

from sandcal.calibrate import Settings, calibrate
from sandcal.errors import Interrupted
from sandcal.seam import SimParams, SimResult
from sandcal.standin import DEFAULT_MASSES, DEFAULT_TRUTH, StandIn, Truth, make_targets
from sandcal.synth.dem_targets import (
    CampaignTruth,
    dem_targets,
    friction_of,
    no_sand_rpm,
    recovery,
    simulate_truth,
)

TRUTH = CampaignTruth(
    period=DEFAULT_TRUTH.period,
    t_stall=DEFAULT_TRUTH.t_stall,
    ced=DEFAULT_TRUTH.ced,
    bulk_density={0.0: 1550.0, 2.0: 1318.0, 4.0: 1290.0},
)


class Recording:
    """A stand-in that records its inputs and can fail or be interrupted."""

    def __init__(self, sim, status=None):
        self.sim, self.calls, self.status = sim, [], status

    @property
    def friction(self):
        return self.sim.friction

    def identity(self):
        return self.sim.identity()

    def __call__(self, p):
        self.calls.append(p)
        if self.status is not None and self.status(p):
            return SimResult(self.status(p), reason="lost atoms")
        return self.sim(p)


def test_noise_free_simulator_gives_the_stand_ins_targets_draw_for_draw():
    # with a model without DEM noise the campaign is make_targets' exactly
    sim = StandIn(noise_rpm=0.0)
    ours = dem_targets(sim, TRUTH, DEFAULT_MASSES, noise_seed=3)
    same = Truth(TRUTH.period, TRUTH.t_stall, TRUTH.ced, TRUTH.bulk_density)  # the stand-in's
    theirs = make_targets(sim, same, DEFAULT_MASSES, seed=3)
    ours.attrs, theirs.attrs = {}, {}
    xr.testing.assert_identical(ours, theirs)


def test_loaded_points_are_the_mean_over_bed_seeds_and_no_sand_is_analytic():
    sim = Recording(StandIn())
    masses = {0.0: (0.0, 10.0), 2.0: (0.0, 7.5)}
    rpm = simulate_truth(sim, TRUTH, masses, bed_seeds=(7, 8))
    assert rpm.attrs["n_runs"] == len(sim.calls) == 2 * 3 * 2  # no run at mass 0
    assert {p.seed for p in sim.calls} == {7, 8}
    for p in sim.calls:
        x = 0.0 if p.ced == 0 else 2.0
        assert p.bulk_density == TRUTH.bulk_density[x]
        assert p.period == TRUTH.period[[k for k, v in TRUTH.t_stall.items() if v == p.t_stall][0]]
    p = SimParams(7.5, 4000.0, 0.2, 8.0, seed=8, bulk_density=1318.0)
    assert float(rpm.sel(moisture=2.0, mass=7.5, point=400.0, bed_seed=8)) == sim.sim(p).rpm
    assert np.isnan(rpm.sel(moisture=0.0, mass=7.5)).all()  # off the plan
    # the no-sand speed of the motor with friction c: w0 / (1 + c w0 / T_stall)
    w0 = 2 * math.pi / 0.2
    base = w0 / (1 + 0.02 * w0 / 8.0) * 60 / (2 * math.pi)
    assert float(rpm.sel(moisture=2.0, mass=0.0, point=400.0, bed_seed=7)) == pytest.approx(base)
    # without target noise the pooled rpm is the mean over the beds
    ds = dem_targets(sim, TRUTH, masses, rpm_se=0.0, baseline_spread=0.0, model_rpm=rpm)
    got = ds.pooled_rpm.sel(moisture=2.0, mass=7.5).values
    np.testing.assert_allclose(got, rpm.sel(moisture=2.0, mass=7.5).mean("bed_seed").values)
    np.testing.assert_allclose(ds.baseline_ref_rpm.values, no_sand_rpm(TRUTH, 0.02))
    assert ds.attrs["bed_seeds"] == [7, 8]


def test_the_calibrations_beds_are_refused():
    with pytest.raises(ValueError, match="other than the calibration"):
        simulate_truth(StandIn(), TRUTH, DEFAULT_MASSES, bed_seeds=(1, 7))
    with pytest.raises(ValueError, match="moistures without"):
        simulate_truth(StandIn(), TRUTH, {6.0: (0.0, 10.0)})


def test_failed_run_is_retried_at_half_step_then_left_out():
    always = Recording(StandIn(), status=lambda p: "failed" if p.mass == 10.0 else None)
    rpm = simulate_truth(always, TRUTH, {0.0: (0.0, 10.0, 12.5)})
    assert sorted(p.dt_scale for p in always.calls if p.mass == 10.0) == [0.5] * 3 + [1.0] * 3
    assert np.isnan(rpm.sel(mass=10.0)).all() and np.isfinite(rpm.sel(mass=12.5)).all()
    stopped = Recording(StandIn(), status=lambda p: "interrupted")
    with pytest.raises(Interrupted):
        simulate_truth(stopped, TRUTH, {0.0: (0.0, 10.0)})


def test_a_campaign_with_a_run_cache_goes_on_where_it_was_stopped(tmp_path):
    """A campaign stopped at its fourth run keeps its first three in the
    cache; the same campaign again runs only the rest, and gives what one
    uninterrupted campaign gives."""
    masses = {0.0: (0.0, 10.0), 2.0: (0.0, 7.5)}
    stopper = Recording(StandIn())
    stopper.status = lambda p: "interrupted" if len(stopper.calls) > 3 else None
    with pytest.raises(Interrupted):
        simulate_truth(stopper, TRUTH, masses, bed_seeds=(7, 8), cache=tmp_path / "campaign")
    again = Recording(StandIn())
    rpm = simulate_truth(again, TRUTH, masses, bed_seeds=(7, 8), cache=tmp_path / "campaign")
    assert len(again.calls) == rpm.attrs["n_runs"] - 3
    assert not set(again.calls) & set(stopper.calls[:3])
    whole = simulate_truth(Recording(StandIn()), TRUTH, masses, bed_seeds=(7, 8))
    xr.testing.assert_identical(rpm, whole)
    # a third time, everything is in the cache
    third = Recording(StandIn())
    dem_targets(third, TRUTH, masses, bed_seeds=(7, 8), cache=tmp_path / "campaign")
    assert third.calls == []


def test_friction_of_the_lammps_model_comes_from_its_config():
    dem = pytest.importorskip("sandcal.dem")
    sim = dem.Simulator(preset="smoke", workdir="unused")
    assert friction_of(sim) == sim.cfg["drive"]["friction_coefficient"]
    with pytest.raises(TypeError):
        friction_of(object())


def _entry(r, name, at):
    """The row of *name* at *at* of a recovery table."""
    return r.isel(entry=int(np.flatnonzero((r.parameter == name) & (r.coordinate == at))[0]))


def _result(**extra):
    pts, mo = [300.0, 400.0], [0.0, 2.0]
    data = {
        "period": ("point", [0.29, 0.2]),
        "period_se": ("point", [0.005, 0.002]),
        "t_stall": ("point", [6.0, 8.0]),
        "t_stall_se": ("point", [0.1, 0.1]),
        "ced": ("moisture", [0.0, 5000.0]),
        "ced_se": ("moisture", [0.0, 500.0]),
        **extra,
    }
    return xr.Dataset(data, coords={"point": pts, "moisture": mo})


def test_recovery_in_standard_errors():
    r = recovery(_result(), TRUTH)
    row = _entry(r, "period", 300.0)
    assert float(row.z) == pytest.approx((0.29 - 0.28) / 0.005)
    row = _entry(r, "ced", 2.0)
    assert float(row.z) == pytest.approx(2.0) and float(row.relative_se) == pytest.approx(0.125)
    assert bool(_entry(r, "ced", 0.0).fixed)  # dry CED held at 0
    assert r.attrs["worst_abs_z"] == pytest.approx(2.0)
    assert "bulk_density" not in r.parameter.values  # absent today: skipped


def test_recovery_checks_the_bulk_density_when_the_result_has_it():
    bulk = {
        "bulk_density": ("moisture", [1550.0, 1418.0]),
        "bulk_density_se": ("moisture", [10.0, 20.0]),
    }
    r = recovery(_result(**bulk), TRUTH)
    row = _entry(r, "bulk_density", 2.0)
    assert float(row.z) == pytest.approx(5.0) and r.attrs["worst_abs_z"] == pytest.approx(5.0)
    undefined = _result(ced_se=("moisture", [0.0, np.nan]))
    assert math.isnan(recovery(undefined, TRUTH).attrs["worst_abs_z"])


def test_calibration_recovers_a_stand_in_campaign_built_on_other_beds():
    sim = StandIn()
    targets = dem_targets(sim, TRUTH, DEFAULT_MASSES, bed_seeds=(7,), noise_seed=1)
    ds = calibrate(targets, sim, settings=Settings(bulk_density=TRUTH.bulk_density))
    r = recovery(ds, TRUTH)
    assert set(r.parameter.values) == {"period", "t_stall", "ced", "bulk_density"}
    # the bulk densities were inputs here: fixed, and equal to the truth
    bulk = r.parameter == "bulk_density"
    assert bool(r.fixed.where(bulk, drop=True).all())
    assert r.attrs["worst_abs_z"] < 3.0, r.to_dataframe()
    wet = (r.parameter == "ced") & (r.coordinate > 0)
    assert (r.relative_se.where(wet, drop=True) <= 0.25).all()


def test_a_contact_law_per_moisture_goes_to_the_runs_with_sand_only():
    # the truth's contact law at 2 % reaches every 2 % run with sand (and its
    # retry), never a dry run; a truth without one reads as before in JSON
    law = CampaignTruth(
        **{**TRUTH.__dict__, "sand": {2: {"wall_friction": 0.2, "rolling_friction": 0.02}}}
    )
    assert law.sand == {2.0: {"rolling_friction": 0.02, "wall_friction": 0.2}}
    assert law.params(2.0, 7.5, 300.0, 7).sand == (
        ("rolling_friction", 0.02),
        ("wall_friction", 0.2),
    )
    assert law.params(2.0, 0.0, 300.0, 7).sand == ()  # no sand, no sand law
    assert law.params(0.0, 10.0, 300.0, 7).sand == ()
    failing = Recording(
        StandIn(), status=lambda p: "failed" if p.dt_scale == 1.0 and p.mass == 7.5 else None
    )
    simulate_truth(failing, law, {0.0: (0.0, 10.0), 2.0: (0.0, 7.5)}, bed_seeds=(7,))
    by_mass = {(p.mass, p.dt_scale): p.sand for p in failing.calls}
    assert by_mass[(7.5, 1.0)] == by_mass[(7.5, 0.5)] == law.params(2.0, 7.5, 300.0, 7).sand
    assert by_mass[(10.0, 1.0)] == ()
    import json

    assert "sand" not in json.loads(TRUTH.as_json())
    assert json.loads(law.as_json())["sand"] == {
        "2": {"rolling_friction": 0.02, "wall_friction": 0.2}
    }


@pytest.mark.parametrize(
    ("sand", "match"),
    [
        ({2.0: {"cohesion": 1.0}}, "not a sand contact setting"),
        ({2.0: {"friction": -0.1}}, "finite number >= 0"),
        ({6.0: {"friction": 0.3}}, "moistures without a true CED"),
    ],
)
def test_a_bad_contact_law_in_the_truth_is_refused(sand, match):
    with pytest.raises(ValueError, match=match):
        CampaignTruth(**{**TRUTH.__dict__, "sand": sand})
