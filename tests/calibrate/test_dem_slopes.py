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
    POLISH_ROUNDS,
    POLISH_STAGE,
    STAGE,
    _at_edge,
    ced_error,
    derivative_weights,
    interpolate,
    nodes,
    polish,
    profile_minimum,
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


def test_interpolate_is_the_parabola_through_the_three_runs():
    xs = [12824.3, 25648.5, 38472.8]
    f = lambda x: 150.0 + 2e-3 * x - 6e-8 * x * x  # noqa: E731
    ys = [f(x) for x in xs]
    for x in (12824.3, 17000.0, 25648.5, 31000.0, 38472.8):
        assert interpolate(xs, ys, x) == pytest.approx(f(x), rel=1e-12)
    # a parabola below 0 is a stalled paddle, 0 rpm
    assert interpolate([0.0, 1.0, 2.0], [10.0, 1.0, 10.0], 1.0) == pytest.approx(1.0)
    assert interpolate([0.0, 1.0, 2.0], [10.0, -5.0, 10.0], 1.0) == 0.0


def test_interpolate_is_piecewise_linear_across_a_stall():
    # step 20's 12.5 kg / 300 kPa: turning at 12,824, stalled at the answer and above
    xs, ys = [12824.3, 25648.5, 38472.8], [33.08, 5.7e-7, 2.7e-7]
    mid = 0.5 * (xs[0] + xs[1])
    assert interpolate(xs, ys, mid) == pytest.approx(0.5 * (33.08 + 5.7e-7), rel=1e-9)
    assert interpolate(xs, ys, 30000.0) == pytest.approx(
        5.7e-7 + (2.7e-7 - 5.7e-7) * (30000.0 - xs[1]) / (xs[2] - xs[1])
    )


def test_profile_minimum_finds_the_weighted_least_squares_ced():
    # rpm linear in the CED at each point, slopes of either sign: the chi-square
    # minimum is sum(g (y - a) / s2) / sum(g^2 / s2), found to the grid's spacing
    xs = [10000.0, 20000.0, 30000.0]
    lines = ((100.0, 2e-3, 131.0, 9.0), (80.0, -1e-3, 62.0, 16.0), (50.0, 4e-3, 128.0, 25.0))
    pts = [(xs, [a + g * x for x in xs], y, s2) for a, g, y, s2 in lines]
    want = sum(g * (y - a) / s2 for a, g, y, s2 in lines) / sum(g * g / s2 for a, g, _, s2 in lines)
    best, chi = profile_minimum(pts, n_grid=20001)
    assert best == pytest.approx(want, abs=(xs[-1] - xs[0]) / 20000)
    assert chi == pytest.approx(sum((a + g * best - y) ** 2 / s2 for a, g, y, s2 in lines))
    # the minimum stays within the runs' span: no extrapolation
    far = [(xs, [100.0 + 1e-3 * x for x in xs], 500.0, 1.0)]
    assert profile_minimum(far)[0] == xs[-1]


def test_derivative_weights_are_exact_for_a_parabola_and_central_at_the_centre():
    f = lambda x: 3.0 - 2e-3 * x + 4e-8 * x * x  # noqa: E731
    df = lambda x: -2e-3 + 8e-8 * x  # noqa: E731
    xs = [12000.0, 24000.0, 36000.0]
    for x in (12000.0, 17000.0, 24000.0, 36000.0):
        w = derivative_weights(xs, x)
        assert sum(wk * f(xk) for wk, xk in zip(w, xs, strict=True)) == pytest.approx(df(x))
    # at the centre: the central difference, and stencil() gives it unchanged
    assert derivative_weights(xs, 24000.0) == pytest.approx([-0.5 / 12000, 0.0, 0.5 / 12000])
    assert stencil(24000.0, 12000.0, at=24000.0) == stencil(24000.0, 12000.0)
    moved = stencil(24000.0, 12000.0, at=17000.0)  # a polished answer: all three runs
    assert [x for x, _ in moved] == xs
    assert sum(w * f(x) for x, w in moved) == pytest.approx(df(17000.0))


def _verified_standin(**kw):
    from dataclasses import replace

    targets = make_targets(StandIn(), seed=0)
    st, _ = search(targets, StandIn(), settings=Settings(verify_rounds=1, max_runs=10**4, **kw))
    assert st.theta_fixed
    return st, replace


def test_polish_brings_a_ced_moved_off_the_answer_back_and_keeps_it():
    st, replace = _verified_standin()
    truth = st.theta.ced[2.0]
    wrong = 1.4 * truth
    # the answer moved off: its points run there (as a verification would)
    st.theta = replace(st.theta, ced={**st.theta.ced, 2.0: wrong})
    st.verified_at = {m: replace(t, ced={**t.ced, 2.0: wrong}) for m, t in st.verified_at.items()}
    moves = polish(st)
    got = moves[2.0]
    assert got["from"] == pytest.approx(wrong) and got["kept"]
    assert got["chi2_after"] < got["chi2_before"]
    assert abs(got["to"] - truth) < 0.25 * abs(wrong - truth)  # most of the way back
    assert st.theta.ced[2.0] == got["to"] == st.verified_at.get(2.0, st.theta).ced[2.0]
    # the table is the polish's runs: each 2 % point's closest run is at the new CED
    for key in (k for k in st.active if k[0] == 2.0 and k[1] > 0):
        runs, drift = st.seed_runs(key)
        assert drift == 0.0 and runs[0].params.ced == got["to"]
        assert runs[0].stage in (POLISH_STAGE, STAGE)
    # --dem-errors after a polish: the slope at the new CED from the same runs
    from sandcal.calibrate.dem_slopes import run_slopes

    n = len(st.runner.records)
    rows = run_slopes(st)
    n_points = len([k for k in st.active if k[0] == 2.0 and k[1] > 0])
    assert len(st.runner.records) == n  # no new run
    assert 0 < len(rows[2.0]) <= n_points  # (a stencil across a stall is left out)


def test_polish_never_makes_the_fit_worse():
    st, _ = _verified_standin()
    before = dict(st.theta.ced)
    moves = polish(st)
    for m, v in moves.items():
        assert v["kept"] == (v["chi2_after"] < v["chi2_before"])
        assert st.theta.ced[m] == (v["to"] if v["kept"] else before[m])
    for m in set(before) - set(moves):  # not moved: the runs fit best at the answer
        assert st.theta.ced[m] == before[m]


def test_polish_needs_a_verified_answer():
    st, _ = search(make_targets(StandIn(), seed=0), StandIn(), settings=Settings())
    n = len(st.runner.records)
    assert polish(st) == {} and len(st.runner.records) == n


def test_dry_run_counts_the_polish_runs(tmp_path):
    from sandcal.calibrate.dryrun import plan
    from sandcal.calibrate.runner import RunCache
    from sandcal.calibrate.targets import select_targets

    targets, cache = make_targets(StandIn(), seed=0), RunCache(tmp_path / "runs")
    s = Settings(dem_polish=True, calibrate_bulk=True, bulk_density={2.0: 1300.0})
    base = plan(
        targets, StandIn(), cache=cache, settings=Settings(**{**s.__dict__, "dem_polish": False})
    )
    rows = plan(targets, StandIn(), cache=cache, settings=s)
    problem = select_targets(targets, None, None, None, min_se=s.min_target_se)
    moist = [t for t in problem.targets if t.mass > 0 and t.moisture > 0]
    # three a moist point and round, the calibrated bulk density too (the bed
    # held at the answer's); the further rounds are the most it runs
    assert len(rows) - len(base) == 3 * POLISH_ROUNDS * len(moist)
    assert {r["phase"] for r in rows[len(base) :]} == {"dem slopes", "dem polish"}


def test_calibration_reports_the_polish():
    from sandcal.calibrate.summary import summary

    s = Settings(verify_rounds=1, dem_polish=True)
    ds = calibrate(make_targets(StandIn(), seed=0), StandIn(), settings=s)
    assert json.loads(ds.attrs["settings"])["dem_polish"] is True
    moves = json.loads(ds.attrs.get("dem_polish", "{}"))
    for k, v in moves.items():
        ced = float(ds["ced"].sel(moisture=float(k)))
        assert ced == pytest.approx(v["to"] if v["kept"] else v["from"], rel=1e-9)
    if moves:
        assert any(x.startswith("DEM polish") for x in summary(ds).splitlines())


@pytest.mark.slow
def test_cli_dem_polish(standin_cli, capsys):
    from sandcal.cli import main

    processed, argv = standin_cli
    assert main([*argv, "--dem-polish", "--verify-rounds", "0"]) == 2  # no verified answer
    err = capsys.readouterr().err
    assert "--dem-polish needs a verified answer" in err and "Traceback" not in err
    assert main([*argv, "--dem-polish", "--verify-rounds", "1", "--error-draws", "0"]) == 0
    import xarray as xr

    with xr.open_dataset(processed / "calibration.nc") as ds:
        assert json.loads(ds.attrs["settings"])["dem_polish"] is True
        assert STAGE in set(ds["sim_stage"].values)
    out = capsys.readouterr().out
    assert ("DEM polish" in out) == ("dem_polish" in ds.attrs)


def test_a_move_to_its_spans_edge_gets_a_further_round():
    st, replace = _verified_standin()
    truth = st.theta.ced[2.0]
    wrong = 3.0 * truth  # two stencil steps (half the CED each) above it
    st.theta = replace(st.theta, ced={**st.theta.ced, 2.0: wrong})
    st.verified_at = {m: replace(t, ced={**t.ced, 2.0: wrong}) for m, t in st.verified_at.items()}
    one = polish(st, rounds=1)[2.0]
    h = max(CED_STEP_MIN, CED_STEP_REL * wrong)
    assert one["kept"] and abs(one["to"] - (wrong - h)) <= 10.0  # stopped at the span's edge
    st.theta = replace(st.theta, ced={**st.theta.ced, 2.0: wrong})
    st.verified_at = {m: replace(t, ced={**t.ced, 2.0: wrong}) for m, t in st.verified_at.items()}
    two = polish(st, rounds=2)[2.0]
    assert two["rounds"] == 2 and two["from"] == pytest.approx(wrong)
    assert abs(two["to"] - truth) < abs(one["to"] - truth)  # the second round went further
    assert two["chi2_after"] < one["chi2_after"] < two["chi2_before"]
    assert two["centre"] == pytest.approx(one["to"])  # the slopes' runs: the last stencil's
    assert st.theta.ced[2.0] == two["to"]


def test_a_move_inside_a_forward_stencils_span_gets_no_further_round():
    # at CED 0 the stencil is forward, 0 / h / 2h: a move past h is inside its
    # span, and one round is enough (the stand-in's 4 % CED lies between h and 2h)
    st, replace = _verified_standin()
    truth = st.theta.ced[4.0]
    assert CED_STEP_MIN < truth < 2 * CED_STEP_MIN
    st.theta = replace(st.theta, ced={**st.theta.ced, 4.0: 0.0})
    st.verified_at = {m: replace(t, ced={**t.ced, 4.0: 0.0}) for m, t in st.verified_at.items()}
    got = polish(st, rounds=2)[4.0]
    assert got["kept"] and got["rounds"] == 1
    assert CED_STEP_MIN < got["to"] < 2 * CED_STEP_MIN - 10.0
    assert abs(got["to"] - truth) < 0.25 * truth


def test_the_polish_span_is_the_stencils():
    assert nodes(24000.0, 12000.0) == [12000.0, 24000.0, 36000.0]
    assert nodes(3000.0, 5000.0) == [3000.0, 8000.0, 13000.0]  # forward near 0
    assert [x for x, _ in stencil(3000.0, 5000.0, at=6000.0)] == nodes(3000.0, 5000.0)
    edge = {"centre": 0.0, "step": 5000.0}
    assert not _at_edge({**edge, "to": 7400.0}) and _at_edge({**edge, "to": 9995.0})
    central = {"centre": 14000.0, "step": 7000.0}
    assert _at_edge({**central, "to": 21000.0}) and _at_edge({**central, "to": 7005.0})
    assert not _at_edge({**central, "to": 19080.0})
    assert not _at_edge({"centre": 5000.0, "step": 5000.0, "to": 0.0})  # the CED's own bound


def _moved_off(st, replace, m, factor):
    wrong = factor * st.theta.ced[m]
    st.theta = replace(st.theta, ced={**st.theta.ced, m: wrong})
    st.verified_at = {k: replace(t, ced={**t.ced, m: wrong}) for k, t in st.verified_at.items()}
    return wrong


def test_a_polished_point_in_contact_gets_its_further_beds():
    from sandcal.calibrate.dem_slopes import BEDS_STAGE

    st, replace = _verified_standin(verify_seeds=2)
    _moved_off(st, replace, 2.0, 1.4)
    got = polish(st)[2.0]
    assert got["kept"]
    lo, hi = st.settings.seed_band
    n_contact = 0
    for key in sorted(k for k in st.active if k[0] == 2.0 and k[1] > 0):
        runs, drift = st.seed_runs(key)
        free, rpm = st.problem.base[key[2]], runs[0].result.rpm
        assert drift == 0.0 and runs[0].params.ced == got["to"]
        if lo * free <= rpm <= hi * free:  # in contact by the polished run's own rpm
            n_contact += 1
            assert len(runs) == 2, key
            bed = runs[1]
            assert bed.stage == BEDS_STAGE and bed.replicate_of == runs[0].key
            assert bed.params == replace(runs[0].params, seed=runs[0].params.seed + 1)
            assert bed.result.rpm != rpm  # another bed: the stand-in's noise differs
            # the point's weight in the fit is the DEM noise of the mean of 2 beds
            t = next(t for t in st.problem.targets if (t.moisture, t.mass, t.point) == key)
            assert st.weights()[2][key] == pytest.approx(math.hypot(t.se, st.sigma / math.sqrt(2)))
        else:
            assert len(runs) == 1, key
    assert n_contact > 0
    n = len(st.runner.records)  # the beds are cached runs: asked again, none is new
    from sandcal.calibrate.dem_slopes import polish_beds

    assert polish_beds(st, {2.0: got}) == n_contact and len(st.runner.records) == n


def test_no_further_beds_with_one_seed_or_a_move_not_kept():
    from sandcal.calibrate.dem_slopes import polish_beds

    st, replace = _verified_standin()  # verify_seeds 1
    _moved_off(st, replace, 2.0, 1.4)
    n0 = len(st.runner.records)
    moves = polish(st)
    assert moves[2.0]["kept"]
    assert not any(r.stage == "dem polish beds" for r in st.runner.records.values())
    assert polish_beds(st, moves) == 0
    st2, _ = _verified_standin(verify_seeds=2)
    assert polish_beds(st2, {2.0: {**moves[2.0], "kept": False}}) == 0
    assert len(st.runner.records) > n0


def test_dry_run_counts_the_polish_beds(tmp_path):
    from sandcal.calibrate.dryrun import plan
    from sandcal.calibrate.runner import RunCache
    from sandcal.calibrate.targets import select_targets

    targets, cache = make_targets(StandIn(), seed=0), RunCache(tmp_path / "runs")
    one = Settings(dem_polish=True, verify_seeds=1)
    two = Settings(**{**one.__dict__, "verify_seeds": 2})
    rows1 = plan(targets, StandIn(), cache=cache, settings=one)
    rows2 = plan(targets, StandIn(), cache=cache, settings=two)
    problem = select_targets(targets, None, None, None, min_se=one.min_target_se)
    lo, hi = two.seed_band
    moist = [t for t in problem.targets if t.mass > 0 and t.moisture > 0]
    in_band = [
        t for t in moist if lo * problem.base[t.point] <= t.rpm <= hi * problem.base[t.point]
    ]
    beds = [r for r in rows2 if r["phase"] == "dem polish bed 2"]
    assert 0 < len(beds) == len(in_band) < len(moist)
    assert all(r["params"].seed == two.seed + 1 for r in beds)
    assert not any(r["phase"].startswith("dem polish bed") for r in rows1)
