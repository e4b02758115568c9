"""Calibrating the moist bulk density with the CED (stage 3): the surrogate's
height-and-weight form against its formula, and recovery of a known answer
from the stand-in, whose static torque has an onset mass like the DEM bed."""

import math

import numpy as np
import pytest

from sandcal.calibrate import Settings, calibrate, summary
from sandcal.calibrate.surrogate import (
    ONSET_WIDTH,
    RHO_REF,
    Surrogate,
    bulk_factor,
    immersion,
)
from sandcal.standin import DEFAULT_TRUTH, StandIn, Truth, make_targets

PRIOR = {0.0: 1550.0, 2.0: 1318.0, 4.0: 1290.0}
TRUTH = Truth(
    DEFAULT_TRUTH.period,
    DEFAULT_TRUTH.t_stall,
    DEFAULT_TRUTH.ced,
    {0.0: 1550.0, 2.0: 1200.0, 4.0: 1150.0},  # looser than the prior: 9 % and 11 %
)
#: the bed reaches the paddle from 5 kg of the reference sand on
SIM = StandIn(onset_mass=5.0, k_static=0.03)


def test_immersion_is_a_smooth_max():
    x = np.array([0.0, 0.3, 0.9, 1.5])
    s = 0.5
    assert np.allclose(immersion(x, s)[[0, 3]], [0.0, 1.0], atol=1e-4)  # far from the onset
    assert immersion(s, s) == pytest.approx(ONSET_WIDTH * math.log(2.0))  # softplus(0)
    assert np.all(np.diff(immersion(x, s)) > 0)


def test_surrogate_sees_a_bed_by_its_height_and_weight():
    """A(m, E, rho) = f A(m/f, E, RHO_REF), f = rho/RHO_REF: the bed of mass m at
    rho stands as high as m/f of the reference sand and weighs f times as much."""
    q = np.array([0.2, 2.3, 1.5, 0.0, 0.4])
    for m, e, rho in ((10.0, 0.0, 1300.0), (7.5, 12000.0, 1150.0), (12.5, 500.0, 1550.0)):
        f = rho / RHO_REF
        assert Surrogate._A(q, m, e, rho) == pytest.approx(f * Surrogate._A(q, m / f, e, RHO_REF))
    assert bulk_factor(0.0) == 1.0  # 0: the simulator's default counts as the reference
    # the scalar path of torque() is the array formula
    s = Surrogate([], {None: 0.0}, 3.0)
    s.q = q
    assert s.torque(2.0, 10.0, 5000.0, 0.0, 1300.0) == pytest.approx(
        float(Surrogate._A(q, 10.0, 5000.0, 1300.0))
    )


@pytest.fixture(scope="module")
def targets():
    return make_targets(SIM, TRUTH, seed=0)


@pytest.fixture(scope="module")
def calibrated(targets):
    return calibrate(targets, SIM, settings=Settings(bulk_density=PRIOR, calibrate_bulk=True))


def test_calibrated_bulk_density_and_ced_recover_the_truth(calibrated):
    ds = calibrated
    assert ds["bulk_density_calibrated"].values.tolist() == [0, 1, 1]
    assert float(ds.bulk_density.sel(moisture=0.0)) == 1550.0  # the dry value is the input
    assert float(ds.bulk_density_se.sel(moisture=0.0)) == 0.0
    for m in (2.0, 4.0):
        row = ds.sel(moisture=m)
        assert float(row.bulk_density_prior) == PRIOR[m]
        for name, true in (("bulk_density", TRUTH.bulk_density[m]), ("ced", TRUTH.ced[m])):
            est, se = float(row[name]), float(row[f"{name}_se"])
            assert np.isfinite(se) and se > 0
            assert abs(est - true) < 3 * se, (name, m, est, se, true)
    assert json_list(ds.attrs["at_search_bound"]) == []
    text = summary(ds)
    assert f"(prior {PRIOR[2.0]:.0f})" in text and "1550 (input)" in text


def test_a_fixed_wrong_bulk_density_biases_the_ced(targets, calibrated):
    """With the bulk density fixed at the (too dense) prior, the CED has to make up
    for the bed that stands too low: it lands many standard errors off the truth."""
    fixed = calibrate(targets, SIM, settings=Settings(bulk_density=PRIOR))
    assert fixed["bulk_density_calibrated"].values.tolist() == [0, 0, 0]
    assert float(fixed.bulk_density.sel(moisture=2.0)) == PRIOR[2.0]
    z = [
        abs(float(fixed.ced.sel(moisture=m)) - TRUTH.ced[m]) / float(fixed.ced_se.sel(moisture=m))
        for m in (2.0, 4.0)
    ]
    assert max(z) > 3.0
    # the joint calibration's CED errors are wider (the bulk density and the CED
    # trade off) and honest: its z-scores are the smaller ones
    for m, zf in zip((2.0, 4.0), z, strict=True):
        row = calibrated.sel(moisture=m)
        assert float(row.ced_se) > float(fixed.ced_se.sel(moisture=m))
        assert abs(float(row.ced) - TRUTH.ced[m]) / float(row.ced_se) < zf


def test_runs_use_the_calibrated_bulk_density_rounded_to_the_bulk_step(calibrated):
    from sandcal.calibrate.search import BULK_STEP

    used = calibrated["sim_bulk_density"].values
    moist = used[(used > 0) & (used != PRIOR[0.0])]
    assert moist.size > 0
    assert np.allclose(moist / BULK_STEP, np.round(moist / BULK_STEP))
    assert len(set(moist.tolist())) > 2  # the search moved the bulk density


def json_list(text):
    import json

    return json.loads(text)


def test_simulate_takes_the_calibrated_bulk_density(calibrated, tmp_path):
    from pathlib import Path

    from sandcal.io.calibration import write_calibration
    from sandcal.single import conditions

    path = tmp_path / "calibration.nc"
    write_calibration(calibrated, path)
    c = conditions(moisture=2.0, mass=10.0, pressure=400.0, calibration=path)
    assert c.bulk_density == pytest.approx(float(calibrated.bulk_density.sel(moisture=2.0)))
    assert c.sources["bulk_density"].startswith("calibrated")
    # a table given by hand wins; the dry value is an input, so it comes from the table
    table = Path(__file__).resolve().parents[2] / "labdata" / "bulk_density.csv"
    c = conditions(moisture=2.0, mass=10.0, pressure=400.0, calibration=path, bulk_density=table)
    assert c.bulk_density == 1318.0
    c = conditions(moisture=0.0, mass=10.0, pressure=400.0, calibration=path, bulk_density=table)
    assert c.bulk_density == 1550.0


def test_a_ced_at_zero_gets_an_upper_limit_and_words():
    """Truth without cohesion at 2 %: the CED lands at 0, with a one-sided 95 %
    limit from the profile of the stage-3 objective, and the summary says in
    words that it is not identified and what would identify it."""
    truth = Truth(
        TRUTH.period, TRUTH.t_stall, {0.0: 0.0, 2.0: 0.0, 4.0: 8000.0}, TRUTH.bulk_density
    )
    ds = calibrate(
        make_targets(SIM, truth, seed=5),  # a draw whose 2 % CED lands at 0
        SIM,
        settings=Settings(bulk_density=PRIOR, calibrate_bulk=True),
    )
    assert float(ds.ced.sel(moisture=2.0)) == 0.0
    assert "ced 2 % (lower bound)" in ds.attrs["at_search_bound"]
    up = float(ds.ced_upper_95.sel(moisture=2.0))
    assert 0 < up < 1.0e5
    assert np.isnan(float(ds.ced_upper_95.sel(moisture=4.0)))
    text = summary(ds)
    assert "CED at 2 % is not identified: consistent with 0" in text
    assert f"below {up:.0f} J/m^3" in text and "--fixed-bulk-density" in text


#: a dry bed that stands looser (higher) in the stirred drum than the poured table's
DRY_TRUTH = Truth(
    DEFAULT_TRUTH.period,
    DEFAULT_TRUTH.t_stall,
    DEFAULT_TRUTH.ced,
    {0.0: 1400.0, 2.0: 1200.0, 4.0: 1150.0},  # dry: 10 % below the table's 1550
)


@pytest.fixture(scope="module")
def dry_targets():
    return make_targets(SIM, DRY_TRUTH, seed=0)


@pytest.fixture(scope="module")
def dry_calibrated(dry_targets):
    sets = Settings(bulk_density=PRIOR, calibrate_bulk=True, calibrate_dry_bulk=True)
    return calibrate(dry_targets, SIM, settings=sets)


def test_the_dry_bulk_density_is_recovered_in_stages_1_and_2(dry_calibrated):
    """With ``calibrate_dry_bulk`` the dry bed's height is a parameter of stages
    1+2, shared by every pressure point: it and the stall torques recover the
    truth within 3 standard errors, and the runs carry it (rounded)."""
    from sandcal.calibrate.search import BULK_STEP

    ds = dry_calibrated
    assert ds["bulk_density_calibrated"].values.tolist() == [1, 1, 1]
    row = ds.sel(moisture=0.0)
    est, se = float(row.bulk_density), float(row.bulk_density_se)
    assert np.isfinite(se) and se > 0
    assert abs(est - DRY_TRUTH.bulk_density[0.0]) < 3 * se, (est, se)
    for p, true in DRY_TRUTH.t_stall.items():
        t, t_se = float(ds.t_stall.sel(point=p)), float(ds.t_stall_se.sel(point=p))
        assert abs(t - true) < 3 * t_se, (p, t, t_se, true)
    dry_runs = ds["sim_bulk_density"].values[
        (ds["sim_mass"].values > 0) & (ds["sim_ced"].values == 0)
    ]
    assert np.allclose(dry_runs / BULK_STEP, np.round(dry_runs / BULK_STEP))
    assert len(set(dry_runs.tolist())) > 1  # the search moved the dry bed
    assert json_list(ds.attrs["at_search_bound"]) == []
    assert f"(prior {PRIOR[0.0]:.0f})" in summary(ds)


def test_a_dry_bed_fixed_at_the_table_biases_the_stall_torques(dry_targets, dry_calibrated):
    """The same targets with the dry bulk density held at the (too dense) table:
    the dry bed stands too low, so the stall torques make up for it and land
    more than 3 standard errors off the truth, with a chi^2 that does not show
    it (a taller bed and a weaker motor slow the paddle alike). The joint
    calibration's stall torques are wider (they trade off against the bed's
    height) and honest: within 3 standard errors."""
    fixed = calibrate(dry_targets, SIM, settings=Settings(bulk_density=PRIOR, calibrate_bulk=True))
    assert float(fixed.bulk_density.sel(moisture=0.0)) == PRIOR[0.0]

    def worst_z(ds):
        return max(
            abs(float(ds.t_stall.sel(point=p)) - t) / float(ds.t_stall_se.sel(point=p))
            for p, t in DRY_TRUTH.t_stall.items()
        )

    assert worst_z(fixed) > 3.0 > worst_z(dry_calibrated)
    for p in DRY_TRUTH.t_stall:
        assert float(dry_calibrated.t_stall_se.sel(point=p)) > float(fixed.t_stall_se.sel(point=p))

    def chi2_dry(ds):
        return json_list(ds.attrs["chi2_reduced"])["dry"]

    assert chi2_dry(fixed) < 1.5  # the bias does not show in the fit
