"""The bed's mass law (``Settings.bulk_mass_exponent``, the column
``mass_exponent`` of ``labdata/bulk_density.csv``): a bed of mass m stands at
``rho (m / 10 kg)^kappa``. The formula, the runs it asks for, the table that
holds it, and a stand-in campaign whose moist bed follows such a law."""

import math

import numpy as np
import pytest

from sandcal.calibrate import Settings, calibrate, summary
from sandcal.calibrate.search import Theta
from sandcal.calibrate.settings import BULK_REFERENCE_MASS, bed_density
from sandcal.calibrate.surrogate import BULK_STEP
from sandcal.errors import InputError
from sandcal.io.labdata import read_bulk_density, read_bulk_mass_exponent
from sandcal.standin import DEFAULT_TRUTH, StandIn, Truth, make_targets

PRIOR = {0.0: 1550.0, 2.0: 1200.0, 4.0: 1150.0}
KAPPA = {2.0: 0.3}
#: the 2 % bed consolidates under its own weight: 7.5 kg at 1102, 12.5 kg at 1285 kg/m^3
TRUTH = Truth(
    DEFAULT_TRUTH.period,
    DEFAULT_TRUTH.t_stall,
    DEFAULT_TRUTH.ced,
    {0.0: 1550.0, 2.0: 1200.0, 4.0: 1150.0},
    KAPPA,
)
SIM = StandIn(onset_mass=5.0, k_static=0.03)


def test_the_law_against_its_formula():
    assert BULK_REFERENCE_MASS == 10.0
    assert bed_density(1200.0, 7.5, 0.3) == pytest.approx(1200.0 * 0.75**0.3)
    assert bed_density(1200.0, 12.5, 0.3) == pytest.approx(1200.0 * 1.25**0.3)
    assert bed_density(1200.0, 10.0, 0.3) == 1200.0  # the reference mass
    assert bed_density(1200.0, 12.5, 0.0) == 1200.0  # no law
    assert bed_density(0.0, 12.5, 0.3) == 0.0  # the simulator's default stays
    assert bed_density(1200.0, 0.0, 0.3) == 1200.0  # no sand
    # the bed height h = m / (rho A) grows as m^(1 - kappa)
    h = [m / bed_density(1200.0, m, 0.3) for m in (7.5, 10.0, 12.5)]
    assert h[2] / h[0] == pytest.approx((12.5 / 7.5) ** 0.7)
    s = Settings(bulk_density=PRIOR, bulk_mass_exponent=KAPPA)
    assert s.mass_exponent(2.0) == 0.3 and s.mass_exponent(4.0) == 0.0
    assert s.bed_density(2.0, 7.5, 1200.0) == bed_density(1200.0, 7.5, 0.3)
    assert s.bed_density(4.0, 7.5, 1150.0) == 1150.0
    assert s.run_inputs(2.0) == (1200.0, (), 0.3)


def test_each_mass_runs_at_its_own_density_rounded_to_the_bulk_step():
    th = Theta({400.0: 8.0}, {400.0: 0.2}, {2.0: 4000.0, 4.0: 8000.0}, {2.0: 1213.0})
    for m in (7.5, 10.0, 12.5):
        p = th.params(2.0, m, 400.0, 1, 1500.0, (), 0.3)  # calibrated: 1213 wins over 1500
        assert p.bulk_density == BULK_STEP * round(1213.0 * (m / 10.0) ** 0.3 / BULK_STEP)
        q = th.params(4.0, m, 400.0, 1, 1150.0, (), 0.3)  # the input, with the law
        assert q.bulk_density == BULK_STEP * round(1150.0 * (m / 10.0) ** 0.3 / BULK_STEP)
    # without a law, the runs are the ones a calibration always asked for: the same keys
    assert th.params(2.0, 7.5, 400.0, 1, 1500.0, ()).bulk_density == 1215.0
    assert th.params(4.0, 7.5, 400.0, 1, 1151.3, (), 0.0).bulk_density == 1151.3
    assert th.params(2.0, 0.0, 400.0, 1, 1500.0, (), 0.3).bulk_density == 0.0  # no sand


@pytest.fixture(scope="module")
def targets():
    return make_targets(SIM, TRUTH, seed=0)


@pytest.fixture(scope="module")
def with_law(targets):
    s = Settings(bulk_density=PRIOR, calibrate_bulk=True, bulk_mass_exponent=KAPPA)
    return calibrate(targets, SIM, settings=s)


@pytest.fixture(scope="module")
def without_law(targets):
    return calibrate(targets, SIM, settings=Settings(bulk_density=PRIOR, calibrate_bulk=True))


def test_with_the_law_the_calibration_recovers_the_truth(with_law):
    ds = with_law
    assert ds.bulk_density_mass_exponent.values.tolist() == [0.0, 0.3, 0.0]
    assert ds.bulk_density_mass_exponent.attrs["units"] == "1"
    for m in (2.0, 4.0):
        row = ds.sel(moisture=m)
        for name, true in (("bulk_density", TRUTH.bulk_density[m]), ("ced", TRUTH.ced[m])):
            est, se = float(row[name]), float(row[f"{name}_se"])
            assert math.isfinite(se) and se > 0
            assert abs(est - true) < 3 * se, (name, m, est, se, true)
    # every 2 % run stood at its mass's density (the bulk density as run, rounded)
    b2 = float(ds.bulk_density.sel(moisture=2.0))
    seen = 0
    for mass, rho, tags in zip(
        ds.sim_mass.values, ds.sim_bulk_density.values, ds.sim_targets.values, strict=True
    ):
        if mass > 0 and tags.startswith("2:"):
            assert rho == pytest.approx(BULK_STEP * round(bed_density(b2, mass, 0.3) / 5), abs=40)
            seen += 1
    assert seen > 0
    assert "x (m/10 kg)^0.3 (prior 1200)" in summary(ds)


def test_without_the_law_the_same_campaign_fits_worse(with_law, without_law):
    """One density at every mass cannot follow a bed that consolidates: the 2 %
    stage's chi-square is larger, its points lie further from the lab's, and a
    looser bed stands in for the cohesion (the 2 % CED falls to 0, 4,000 true)."""
    import json

    chi_law = json.loads(with_law.attrs["chi2_reduced"])
    chi_one = json.loads(without_law.attrs["chi2_reduced"])
    assert chi_one["2.0"] > 1.5 * chi_law["2.0"], (chi_one, chi_law)
    assert chi_law["2.0"] < 1.5
    assert float(without_law.ced.sel(moisture=2.0)) < 0.1 * TRUTH.ced[2.0]
    assert float(with_law.ced.sel(moisture=2.0)) > 0.25 * TRUTH.ced[2.0]
    d_law = with_law.difference.sel(moisture=2.0).values
    d_one = without_law.difference.sel(moisture=2.0).values
    assert np.sqrt(np.nanmean(d_one**2)) > np.sqrt(np.nanmean(d_law**2))


def write(tmp_path, text):
    f = tmp_path / "bulk_density.csv"
    f.write_text(text)
    return f


def test_the_table_holds_the_law_in_an_optional_column(tmp_path):
    f = write(
        tmp_path,
        "# bed heights measured in the drum at 7.5 and 12.5 kg\n"
        "moisture_percent,bulk_density_kg_m3,mass_exponent\n"
        "0,1550,\n"
        "2,1108,0.31\n"
        "4,1290,0\n",
    )
    assert read_bulk_mass_exponent(f) == {2.0: 0.31}
    assert read_bulk_density(f) == {0.0: 1550.0, 2.0: 1108.0, 4.0: 1290.0}
    plain = write(tmp_path, "moisture_percent,bulk_density_kg_m3\n0,1550\n2,1318\n")
    assert read_bulk_mass_exponent(plain) == {}  # no column: no law


@pytest.mark.parametrize(
    "cell, words",
    [("abc", "is not a number"), ("1.2", "between -1 and 1"), ("-1", "between -1 and 1")],
)
def test_a_bad_exponent_names_the_file_the_line_and_the_value(tmp_path, cell, words):
    f = write(
        tmp_path,
        "# comment\nmoisture_percent,bulk_density_kg_m3,mass_exponent\n0,1550,\n\n2,1108," + cell,
    )
    with pytest.raises(InputError) as err:
        read_bulk_mass_exponent(f)
    text = str(err.value)
    assert words in text and f"{f}:5:" in text and cell in text


def test_simulate_runs_a_bed_at_its_masss_density(with_law, tmp_path):
    """``sandcal simulate``: the table's law where the bulk density is the
    table's, the calibration's law where it is the calibration's."""
    from sandcal.io.calibration import write_calibration
    from sandcal.single import conditions

    table = write(
        tmp_path, "moisture_percent,bulk_density_kg_m3,mass_exponent\n0,1550,\n2,1108,0.31\n"
    )
    c = conditions(moisture=2.0, mass=7.5, ced=0.0, period=0.2, t_stall=8.0, bulk_density=table)
    assert c.bulk_density == pytest.approx(1108.0 * 0.75**0.31)
    assert "(the bed's mass law)" in c.sources["bulk_density"]
    c = conditions(moisture=0.0, mass=12.5, ced=0.0, period=0.2, t_stall=8.0, bulk_density=table)
    assert c.bulk_density == 1550.0  # no law for dry sand
    path = tmp_path / "calibration.nc"
    write_calibration(with_law, path)
    c = conditions(moisture=2.0, mass=12.5, pressure=400.0, calibration=path)
    b2 = float(with_law.bulk_density.sel(moisture=2.0))
    assert c.bulk_density == pytest.approx(b2 * 1.25**0.3)
    assert c.sources["bulk_density"].startswith("calibrated")
