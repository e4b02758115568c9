"""The moist CEDs' errors from the DEM's own slopes (``Settings.dem_errors``,
``sandcal.calibrate.dem_slopes``): the stencils and the error against their
formulas, and a stand-in calibration, whose runs are the truth the slopes are
read from (no LAMMPS)."""

import json
import math

import pytest

from sandcal.calibrate import Settings, calibrate
from sandcal.calibrate.calibration import search
from sandcal.calibrate.dem_slopes import (
    CED_STEP_MIN,
    CED_STEP_REL,
    STAGE,
    ced_error,
    slope,
    slope_errors,
    stencil,
)
from sandcal.calibrate.uncertainty import parameter_errors
from sandcal.standin import StandIn, make_targets


def _exact(f, x0, h, lo=0.0):
    return sum(w * f(x) for x, w in stencil(x0, h, lo))


def test_stencils_are_exact_for_a_quadratic():
    def f(x):
        return 3.0 + 2e-3 * x - 4e-8 * x**2

    def df(x):
        return 2e-3 - 8e-8 * x

    central = stencil(12000.0, 6000.0)
    assert [x for x, _ in central] == [6000.0, 18000.0]
    assert _exact(f, 12000.0, 6000.0) == pytest.approx(df(12000.0), rel=1e-12)
    forward = stencil(3000.0, 5000.0)  # the CED cannot go below 0
    assert [x for x, _ in forward] == [3000.0, 8000.0, 13000.0]
    assert _exact(f, 3000.0, 5000.0) == pytest.approx(df(3000.0), rel=1e-12)


def test_slope_noise_factor_and_jumps():
    g, q = slope([(-0.5 / 5000, 100.0), (0.5 / 5000, 80.0)])
    assert g == pytest.approx(-20.0 / 10000.0)
    assert q == pytest.approx(2 * (0.5 / 5000) ** 2)  # var = sigma^2 (w1^2 + w2^2)
    assert slope([(-0.5 / 5000, 12.0), (0.5 / 5000, 0.0)]) is None  # stall on one side
    # stalled in every run: no slope, and no run noise to take off (a 0 with the
    # correction would count as negative information)
    assert slope([(-0.5 / 5000, 0.0), (0.5 / 5000, 0.0)]) is None
    # the DEM's stalled runs end at a few 1e-7 rpm, not at 0 (step 20's
    # 12.5 kg / 300 kPa at 38,473 J/m^3: 2.7e-7 rpm): still a stall
    assert slope([(-0.5 / 5000, 33.08), (0.5 / 5000, 2.7e-7)]) is None
    assert slope([(-0.5 / 5000, 5.7e-7), (0.5 / 5000, 2.7e-7)]) is None
    # a slow paddle that turns is not one: 0.01 rpm is 1e-3 rad/s
    assert slope([(-0.5 / 5000, 0.01), (0.5 / 5000, 5.0)]) is not None


def test_stalled_is_the_surrogates_stall_threshold():
    from sandcal.calibrate.settings import RAD_PER_RPM, STALL_OMEGA, is_stalled

    assert is_stalled(0.0) and is_stalled(2.7e-7)
    assert is_stalled(STALL_OMEGA / RAD_PER_RPM) and not is_stalled(
        1.01 * STALL_OMEGA / RAD_PER_RPM
    )


def test_error_takes_off_the_slopes_own_noise():
    sigma = 8.0
    rows = [(4e-3, 2e-8, 100.0), (1e-3, 2e-8, 64.0), (-2e-3, 2e-8, 81.0)]
    F = sum((g * g - sigma**2 * q) / s2 for g, q, s2 in rows)
    assert ced_error(rows, sigma) == pytest.approx(1 / math.sqrt(F), rel=1e-12)
    assert ced_error(rows, 0.0) < ced_error(rows, sigma)
    # a slope at the noise level (two runs 8 rpm noisy each, 10,000 J/m^3 apart)
    # tells nothing about the CED
    q = 2 * (0.5 / 5000) ** 2
    noise = math.sqrt(q) * sigma
    assert ced_error([(noise, q, 50.0)] * 9, sigma) == math.inf


@pytest.fixture(scope="module")
def pair():
    targets = make_targets(StandIn(), seed=0)
    plain, _ = search(targets, StandIn(), settings=Settings())
    slopes, _ = search(targets, StandIn(), settings=Settings(dem_errors=True))
    return plain, slopes


def test_the_slopes_cost_two_runs_a_moist_point(pair):
    plain, st = pair
    moist_points = [k for k in st.active if k[0] > 0 and k[1] > 0]
    extra = [r for r in st.runner.records.values() if r.stage == STAGE]
    assert len(st.runner.records) == len(plain.runner.records) + len(extra)
    ceds = {m: st.theta.ced[m] for m in st.dem_slopes}
    assert set(ceds) == {k[0] for k in moist_points}
    # each stencil's runs are new but for a forward difference's first one (the
    # answer's own run, which no verification round made here)
    xs = {
        m: [x for x, _ in stencil(e, max(CED_STEP_MIN, CED_STEP_REL * e))] for m, e in ceds.items()
    }
    n_fwd = sum(len(xs[k[0]]) == 3 for k in moist_points)
    assert len(extra) == 2 * len(moist_points) + n_fwd
    on_stencil = [x for v in xs.values() for x in v]
    for r in extra:
        assert any(abs(r.params.ced - x) <= 1e-4 * max(x, 1.0) for x in on_stencil)


def test_on_a_stand_in_the_dem_slopes_agree_with_the_surrogate(pair):
    # the stand-in's surrogate is of its own kind and the bulk density is fixed
    # (no valley), so the DEM's slopes give errors of the linear ones' size
    _, st = pair
    _, lin, chi = parameter_errors(st)
    dem = slope_errors(st, st.dem_slopes, chi)
    assert set(dem) == {("ced", m) for m in st.dem_slopes}
    for k, v in dem.items():
        assert 0.7 < v / lin[k] < 1.4, (k, v, lin[k])  # 0.79, 0.92 measured


def test_no_slopes_where_the_bulk_density_is_calibrated():
    s = Settings(dem_errors=True, calibrate_bulk=True, bulk_density={2.0: 1550.0, 4.0: 1550.0})
    st, _ = search(make_targets(StandIn(), seed=0), StandIn(), settings=s)
    assert st.dem_slopes == {}
    assert not [r for r in st.runner.records.values() if r.stage == STAGE]


def test_calibration_reports_the_dem_errors_in_place_of_the_surrogates():
    ds = calibrate(make_targets(StandIn(), seed=0), StandIn(), settings=Settings(dem_errors=True))
    got = json.loads(ds.attrs["dem_slope_errors"])
    assert set(got) == {"ced 2", "ced 4"}
    for key, v in got.items():
        m = float(key.split()[1])
        assert float(ds["ced_se"].sel(moisture=m)) == pytest.approx(v["dem"], rel=1e-12)
        assert v["dem"] > 0 and v["surrogate"] > 0
    assert json.loads(ds.attrs["settings"])["dem_errors"] is True
    from sandcal.calibrate.summary import summary

    line = next(x for x in summary(ds).splitlines() if "DEM's own slopes" in x)
    assert "CED 2 %: ± " in line and "(surrogate ± " in line


def test_dry_run_counts_the_slopes_runs(tmp_path):
    from sandcal.calibrate.dryrun import plan
    from sandcal.calibrate.runner import RunCache
    from sandcal.calibrate.targets import select_targets

    targets, cache = make_targets(StandIn(), seed=0), RunCache(tmp_path / "runs")
    base = plan(targets, StandIn(), cache=cache)
    s = Settings(dem_errors=True)
    rows = plan(targets, StandIn(), cache=cache, settings=s)
    problem = select_targets(targets, None, None, None, min_se=s.min_target_se)
    moist = [t for t in problem.targets if t.mass > 0 and t.moisture > 0]
    assert len(rows) - len(base) == 2 * len(moist)
    assert {r["phase"] for r in rows[len(base) :]} == {"dem slopes"}
    calibrated = Settings(dem_errors=True, calibrate_bulk=True, bulk_density={2.0: 1300.0})
    # the 2 % bulk density calibrated: only the 4 % points
    n4 = sum(t.moisture == 4.0 for t in moist)
    assert len(plan(targets, StandIn(), cache=cache, settings=calibrated)) - len(base) == 2 * n4


@pytest.mark.slow
def test_cli_dem_errors(standin_cli, capsys):
    from sandcal.cli import main

    processed, argv = standin_cli
    assert main([*argv, "--dem-errors"]) == 2  # the bulk density calibrated: refused
    err = capsys.readouterr().err
    assert "--dem-errors needs --fixed-bulk-density" in err and "Traceback" not in err
    argv = [*argv, "--dem-errors", "--fixed-bulk-density", "--verify-rounds", "0"]
    assert main([*argv, "--error-draws", "0"]) == 0
    import xarray as xr

    with xr.open_dataset(processed / "calibration.nc") as ds:
        assert json.loads(ds.attrs["settings"])["dem_errors"] is True
        assert json.loads(ds.attrs["dem_slope_errors"])
        assert STAGE in set(ds["sim_stage"].values)
