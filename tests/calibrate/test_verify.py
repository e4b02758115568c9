"""Verification rounds: the table at the final parameters, not the closest run."""

import json

import numpy as np
import pytest

from _recorder import Recorder
from sandcal.calibrate import Settings, calibrate
from sandcal.standin import StandIn, make_targets

SIM = StandIn()


@pytest.fixture(scope="module")
def targets():
    return make_targets(SIM, seed=5)


def _sand_drift(ds):
    d = ds.model_drift.sel(mass=ds.mass[ds.mass > 0]).values
    return d[np.isfinite(d)]


def test_without_verification_the_table_holds_runs_away_from_the_answer(targets):
    ds = calibrate(targets, SIM)
    drift = _sand_drift(ds)
    assert (drift > 0).sum() > 0
    assert drift.max() <= ds.attrs["tolerance_rpm"]


def test_verification_runs_the_table_at_the_final_parameters(targets):
    plain = calibrate(targets, SIM)
    ds = calibrate(targets, SIM, settings=Settings(verify_rounds=2, max_runs=200))
    drift = _sand_drift(ds)
    n_off = int((_sand_drift(plain) > 0).sum())
    # each round runs the points whose closest run was not at the parameters
    assert ds.attrs["n_simulations_new"] >= plain.attrs["n_simulations_new"] + n_off
    stages = [str(s) for s in ds.sim_stage.values]
    assert sum(s == "verify final" for s in stages) >= n_off
    # the answer is the one the last round was run at: every table value is a run there
    assert (drift == 0.0).all()
    keys = set(ds.model_sim_key.sel(mass=ds.mass[ds.mass > 0]).values.ravel()) - {""}
    i = [k in keys for k in ds.sim_key.values]
    for p in ds.point.values:
        at_p = [
            j
            for j, ok in enumerate(i)
            if ok
            and abs(ds.sim_period.values[j] - float(ds.period.sel(point=p)))
            < 1e-5 * float(ds.period.sel(point=p))
        ]
        assert at_p
    # and the surrogate refitted on them would hardly move (the stand-in is smooth)
    assert 0.0 <= ds.attrs["verify_moved_rpm"] <= ds.attrs["tolerance_rpm"]
    from sandcal.calibrate import summary

    assert "verified: every point with sand was run at the reported parameters" in summary(ds)
    assert "(converged)" in summary(ds)
    # converged: the last round is the answer, and the summary names no other
    assert ds.attrs["verify_round"] == len(json.loads(ds.attrs["verify_chi2"])) >= 1
    assert "the answer is verification round" not in summary(ds)
    # the stand-in's response is smooth: verified or not, the same fit
    assert ds.attrs["rms_difference"] == pytest.approx(plain.attrs["rms_difference"], abs=3.0)


def test_a_verification_round_respects_the_run_budget(targets):
    plain = calibrate(targets, SIM)
    cap = plain.attrs["n_simulations_new"] + 2
    ds = calibrate(targets, SIM, settings=Settings(verify_rounds=2, max_runs=cap))
    assert ds.attrs["n_simulations_new"] == cap
    # the points the cap left out are named as not run at the answer
    n_off = int((_sand_drift(ds) > 0).sum())
    assert n_off > 0 and ds.attrs["n_unverified"] == n_off
    from sandcal.calibrate import summary

    assert f"{n_off} points with sand were not run at them" in summary(ds)


def test_cli_option_reaches_the_settings(standin_cli):
    import json

    import xarray as xr

    from sandcal.cli import main

    processed, argv = standin_cli
    assert main([*argv, "--no-figures", "--verify-rounds", "1"]) == 0
    ds = xr.open_dataset(processed / "calibration.nc")
    assert json.loads(ds.attrs["settings"])["verify_rounds"] == 1
    assert "verify final" in {str(s) for s in ds.sim_stage.values}


class _WorseAfter(Recorder):
    """The stand-in, except that every run with sand after the first *n* calls
    turns *offset* rpm slower: a model whose response jumps after a round."""

    def __init__(self, sim, n, offset):
        super().__init__(sim)
        self.n, self.offset = n, offset

    def __call__(self, p):
        from dataclasses import replace

        res = super().__call__(p)
        if len(self.calls) > self.n and p.mass > 0:
            res = replace(res, rpm=max(res.rpm + self.offset, 0.0))
        return res


def test_the_answer_is_the_verified_round_that_fits_best(targets):
    """Two rounds, not converged after the first: when the second round's runs
    fit worse, the answer is the first round's parameters, runs and errors."""
    from sandcal.calibrate import summary

    # a tolerance far below the noise: the first round does not converge
    settings = Settings(verify_rounds=1, max_runs=300, tol_sigma=0.05)
    count = Recorder(SIM)
    one = calibrate(targets, count, settings=settings)
    assert one.attrs["verify_moved_rpm"] > one.attrs["tolerance_rpm"]
    two_settings = Settings(verify_rounds=2, max_runs=300, tol_sigma=0.05)
    worse = calibrate(targets, _WorseAfter(SIM, len(count.calls), -60.0), settings=two_settings)
    assert worse.attrs["n_simulations_new"] > len(count.calls)  # the second round ran
    chi2 = json.loads(worse.attrs["verify_chi2"])
    assert len(chi2) == 2 and chi2[1] > chi2[0]
    assert worse.attrs["verify_round"] == 1
    # the answer and its table are the first round's, run for run
    for name in ("period", "t_stall", "ced", "model_rpm", "difference", "ced_se", "period_se"):
        np.testing.assert_allclose(worse[name].values, one[name].values, equal_nan=True)
    assert worse.attrs["rms_difference"] == pytest.approx(one.attrs["rms_difference"])
    assert "the answer is verification round 1 of 2" in summary(worse)


def test_blend_goes_part_of_the_way_per_parameter():
    from sandcal.calibrate.calibration import blend
    from sandcal.calibrate.search import Theta

    a = Theta({300: 2.0}, {300: 0.26}, {2.0: 0.0, 4.0: 16000.0}, {4.0: 880.0})
    b = Theta({300: 3.0}, {300: 0.30}, {2.0: 4000.0, 4.0: 34000.0}, {4.0: 960.0, 0.0: 1550.0})
    m = blend(a, b, 0.25)
    assert m.t_stall[300] == pytest.approx(2.0 + 0.25 * 1.0)
    assert m.period[300] == pytest.approx(0.26 + 0.25 * 0.04)
    assert m.ced == pytest.approx({2.0: 1000.0, 4.0: 16000.0 + 0.25 * 18000.0})
    # a parameter only one of them has keeps its value
    assert m.bulk == pytest.approx({4.0: 880.0 + 0.25 * 80.0, 0.0: 1550.0})
    assert blend(a, b, 0.0).ced == a.ced and blend(a, b, 1.0).ced == b.ced


def _spy_blend(monkeypatch):
    from sandcal.calibrate import calibration

    calls, original = [], calibration.blend

    def spy(a, b, step):
        out = original(a, b, step)
        calls.append((a, b, step, out))
        return out

    monkeypatch.setattr(calibration, "blend", spy)
    return calls


@pytest.mark.parametrize("step", [0.5, 0.0])
def test_a_round_that_fits_worse_is_followed_by_a_backtrack(targets, monkeypatch, step):
    """After a round whose runs fit worse than the first's, the third round is
    run half of the way from the first round's parameters to the second's
    (``backtrack_step``); with 0, at the refitted optimum."""
    from sandcal.calibrate import summary

    count = Recorder(SIM)
    one = calibrate(
        targets, count, settings=Settings(verify_rounds=1, max_runs=300, tol_sigma=0.05)
    )
    calls = _spy_blend(monkeypatch)
    sim = _WorseAfter(SIM, len(count.calls), -60.0)
    settings = Settings(verify_rounds=3, max_runs=400, tol_sigma=0.05, backtrack_step=step)
    ds = calibrate(targets, sim, settings=settings)
    chi2 = json.loads(ds.attrs["verify_chi2"])
    assert len(chi2) == 3 and chi2[1] > chi2[0]
    if step == 0.0:
        assert calls == [] and json.loads(ds.attrs["verify_backtracks"]) == []
        return
    assert json.loads(ds.attrs["verify_backtracks"]) == [3]
    a, b, got_step, mid = calls[0]
    assert got_step == 0.5
    # from the first round's parameters (the answer of a one-round calibration)
    for p in ds.point.values:
        assert a.period[int(p)] == pytest.approx(float(one.period.sel(point=p)))
        assert mid.period[int(p)] == pytest.approx((a.period[int(p)] + b.period[int(p)]) / 2)
    # towards the second round's parameters (it ran there), and the third
    # round ran the points with sand at the blended drive, every point
    sand = [c for c in sim.calls if c.mass > 0]
    for p in ds.point.values:
        assert b.period[int(p)] != pytest.approx(a.period[int(p)])
        for want in (b.period[int(p)], mid.period[int(p)]):
            assert any(c.period == pytest.approx(want, rel=1e-5) for c in sand)  # 6 digits
    # every round after the first ran 60 rpm slow, the backtrack too: round 1 stays the answer
    assert ds.attrs["verify_round"] == 1
    assert "backtracked (half of the way from the best round to the worse one): round 3" in summary(
        ds
    )


def test_a_worse_round_is_backtracked_even_when_the_surrogate_calls_it_converged(
    targets, monkeypatch
):
    """Converged after a worse round means only that the refit would stay at
    the worse place: the next round is still the backtrack (round 2 is made
    to converge by the surrogate's test, ``_moved`` 0, and to fit worse)."""
    from sandcal.calibrate import calibration

    count = Recorder(SIM)
    calibrate(targets, count, settings=Settings(verify_rounds=1, max_runs=300, tol_sigma=0.05))
    moved = iter([1e6, 0.0, 0.0])
    monkeypatch.setattr(calibration, "_moved", lambda st, theta_v: next(moved))
    calls = _spy_blend(monkeypatch)
    sim = _WorseAfter(SIM, len(count.calls), -60.0)
    settings = Settings(verify_rounds=3, max_runs=400, tol_sigma=0.05)
    ds = calibrate(targets, sim, settings=settings)
    chi2 = json.loads(ds.attrs["verify_chi2"])
    assert len(chi2) == 3 and chi2[1] > chi2[0]
    assert len(calls) == 1 and json.loads(ds.attrs["verify_backtracks"]) == [3]
    # without a worse round, a converged round ends the verification
    moved = iter([0.0])
    one = calibrate(targets, SIM, settings=settings)
    assert len(json.loads(one.attrs["verify_chi2"])) == 1


class _ShiftedRounds(Recorder):
    """The stand-in, except that moist-sand runs (CED > 0) among calls
    [*a*, *b*) turn *moist* rpm faster and dry-sand runs from call *b* on turn
    *dry* times as fast (a factor: a run that turned does not stall, which
    the surrogate's stall memory would take for a change of regime): round 1
    fits the moist stages badly, round 2 the dry one."""

    def __init__(self, sim, a, b, moist, dry):
        super().__init__(sim)
        self.a, self.b, self.moist, self.dry = a, b, moist, dry
        self.results = []

    def __call__(self, p):
        from dataclasses import replace

        res = super().__call__(p)
        i = len(self.calls) - 1
        if p.mass > 0 and p.ced > 0 and self.a <= i < self.b:
            res = replace(res, rpm=res.rpm + self.moist)
        elif p.mass > 0 and p.ced == 0 and i >= self.b:
            res = replace(res, rpm=res.rpm * self.dry)
        self.results.append(res)
        return res


def _calls_after(targets, rounds):
    count = Recorder(SIM)
    settings = Settings(verify_rounds=rounds, max_runs=300, tol_sigma=0.05, combine_tol=0.0)
    calibrate(targets, count, settings=settings)
    return len(count.calls)


@pytest.mark.parametrize("tol", [0.25, 0.0])
def test_each_moisture_takes_the_round_that_fits_it_best(targets, tol):
    """Round 1's moist runs are 40 rpm fast, round 2's dry runs 30 % slow:
    with the rounds' drives alike, the answer takes the dry stage (and the
    drive) from round 1 and the moist stages from round 2, and its table holds
    those runs; ``combine_tol`` 0 keeps one round."""
    from sandcal.calibrate import summary

    a, b = _calls_after(targets, 0), _calls_after(targets, 1)
    sim = _ShiftedRounds(SIM, a, b, moist=40.0, dry=0.7)
    settings = Settings(verify_rounds=2, max_runs=300, tol_sigma=0.05, combine_tol=tol)
    ds = calibrate(targets, sim, settings=settings)
    chi2 = json.loads(ds.attrs["verify_chi2"])
    per = json.loads(ds.attrs["verify_stage_chi2"])
    assert len(chi2) == 2 and len(per) == 2
    assert [sum(d.values()) for d in per] == pytest.approx(chi2)
    # each round fits one stage worse than the other round does
    assert per[0]["0"] < per[1]["0"] and per[1]["2"] < per[0]["2"] and per[1]["4"] < per[0]["4"]
    stages = json.loads(ds.attrs["verify_stage_rounds"])
    if tol == 0.0:
        assert len(set(stages.values())) == 1
        assert ds.attrs["verify_round"] == 1 + chi2.index(min(chi2))
        return
    assert stages == {"0": 1, "2": 2, "4": 2}
    assert ds.attrs["verify_combine_drift_rpm"] <= tol * ds.attrs["dem_noise_rpm"]
    # the drive and the dry stage are round 1's (the calls of round 1: [a, b))
    r1 = [c for c in sim.calls[a:b] if c.mass > 0]
    r2 = [(c, r) for c, r in zip(sim.calls[b:], sim.results[b:], strict=True) if c.mass > 0]
    for p in ds.point.values:
        assert any(c.period == pytest.approx(float(ds.period.sel(point=p)), rel=1e-5) for c in r1)
    # each moist CED is the one round 2 ran at, and its table values are round 2's runs
    for m in (2.0, 4.0):
        ced = float(ds.ced.sel(moisture=m))
        assert any(c.ced == pytest.approx(ced, rel=1e-5) for c, _ in r2)
        assert not any(c.ced == pytest.approx(ced, rel=1e-5) for c in r1 if c.ced > 0)
        for mass in ds.mass.values:
            for p in ds.point.values:
                got = float(ds.model_rpm.sel(moisture=m, mass=mass, point=p))
                if mass == 0 or not np.isfinite(got) or got == 0.0:
                    continue  # a stalled run stands for every bed that resists no less
                want = [  # a run there before round 1 (in the search) counts too
                    r.rpm
                    for c, r in zip(sim.calls, sim.results, strict=True)
                    if c.mass == mass and c.ced == pytest.approx(ced, rel=1e-5) and c.seed == 1
                ]
                assert any(got == pytest.approx(w) for w in want)
    # the combination fits better than either round, and the summary says how it was made
    assert sum(per[r - 1][m] for m, r in stages.items()) < min(chi2)
    text = summary(ds)
    assert "the answer combines the verification rounds per moisture" in text
    assert "0 % from round 1, 2 % from round 2, 4 % from round 2" in text


def test_combine_keeps_one_round_when_the_drives_differ():
    """``combine`` on a fake surrogate whose rpm is the period's: rounds whose
    drives differ by more than the tolerance are not combined."""
    from types import SimpleNamespace

    from sandcal.calibrate.calibration import combine, combined
    from sandcal.calibrate.search import Theta

    def theta(period, ced):
        return Theta({300.0: 2.0}, {300.0: period}, {0.0: 0.0, 2.0: ced}, {2.0: 900.0 + ced})

    st = SimpleNamespace(
        settings=Settings(combine_tol=0.25),
        sigma=8.0,
        S=object(),
        active={(0.0, 10.0, 300.0), (2.0, 10.0, 300.0)},
        predict=lambda key, p: 1000.0 * p.period,  # 1 rpm per ms of period
    )
    by_stage = [{0.0: 1.0, 2.0: 9.0}, {0.0: 5.0, 2.0: 2.0}]
    # periods 1 ms apart: 1 rpm <= 0.25 * 8 rpm; the total falls from 7 (round 2) to 3
    thetas = [theta(0.260, 1000.0), theta(0.261, 3000.0)]
    choice, drift = combine(st, thetas, by_stage, best=1)
    assert choice == {0.0: 0, 2.0: 1} and drift == pytest.approx(1.0)
    both = combined(thetas, choice)
    assert both.period == {300.0: 0.260} and both.ced[2.0] == 3000.0 and both.bulk[2.0] == 3900.0
    # 3 ms apart: 3 rpm > 2 rpm, no combination; the best single round stays
    thetas = [theta(0.260, 1000.0), theta(0.263, 3000.0)]
    assert combine(st, thetas, by_stage, best=1) == ({0.0: 1, 2.0: 1}, 0.0)
    # a tie goes to the best single round
    tie = [{0.0: 1.0, 2.0: 2.0}, {0.0: 1.0, 2.0: 2.0}]
    assert combine(st, [theta(0.26, 0.0)] * 2, tie, best=1)[0] == {0.0: 1, 2.0: 1}


def test_a_moist_stage_takes_a_complete_run_set_of_the_search_that_fits_clearly_better(targets):
    """Round 1's moist runs are 40 rpm fast: each moist stage then takes its
    CED, bulk density and table from a complete set of the search's own runs
    at one bed (``calibration.run_sets``), whose chi-square beats the round's
    by more than the likelihood-ratio margin; the drive stays round 1's."""
    from scipy.stats import chi2 as chi2_dist

    from sandcal.calibrate import summary
    from sandcal.calibrate.calibration import set_margin

    a = _calls_after(targets, 0)
    sim = _ShiftedRounds(SIM, a, 10**9, moist=40.0, dry=1.0)
    settings = Settings(verify_rounds=1, max_runs=300, tol_sigma=0.05, combine_tol=0.25)
    ds = calibrate(targets, sim, settings=settings)
    sets = json.loads(ds.attrs["verify_stage_sets"])
    per = json.loads(ds.attrs["verify_stage_chi2"])
    assert set(sets) == {"2", "4"}
    assert json.loads(ds.attrs["verify_stage_rounds"]) == {"0": 1, "2": 0, "4": 0}
    for m, s in sets.items():
        assert s["chi2"] + set_margin(settings, float(m)) < per[0][m]
        assert "stage 3" in s["runs"]
    dof = 1 + int(settings.bulk_calibrated(2.0))  # the CED, and the bulk density if calibrated
    assert set_margin(settings, 2.0) == pytest.approx(chi2_dist.ppf(0.95, dof))
    # the drive is round 1's; each moist table value is a run of the search, none of round 1
    r1 = [c for c in sim.calls[a:] if c.mass > 0]
    for p in ds.point.values:
        assert any(c.period == pytest.approx(float(ds.period.sel(point=p)), rel=1e-5) for c in r1)
    for m in (2.0, 4.0):
        ced = float(ds.ced.sel(moisture=m))
        for mass in ds.mass.values[ds.mass.values > 0]:
            for p in ds.point.values:
                got = float(ds.model_rpm.sel(moisture=m, mass=mass, point=p))
                if not np.isfinite(got):
                    continue
                early = [
                    r.rpm
                    for c, r in zip(sim.calls[:a], sim.results[:a], strict=True)
                    if c.mass == mass and c.ced == pytest.approx(ced, rel=1e-5)
                ]
                assert any(got == pytest.approx(w) for w in early)
    assert "from the runs of 'stage 3" in summary(ds)


def test_a_verified_answers_reduced_chi2_is_that_of_its_table(targets):
    """With a verification round the reduced chi-square per stage is the
    table's (the runs at the answer against the experiment, each point's
    error its lab error and the DEM noise over the number of its beds), not
    the surrogate's view of it."""
    import math

    ds = calibrate(targets, SIM, settings=Settings(verify_rounds=1, max_runs=200))
    chi = json.loads(ds.attrs["chi2_reduced"])
    noise = ds.attrs["dem_noise_rpm"]
    for m in (2.0, 4.0):
        s = ds.sel(moisture=m, mass=ds.mass[ds.mass > 0])
        z2 = []
        for mass in s.mass.values:
            for p in s.point.values:
                at = s.sel(mass=mass, point=p)
                if not np.isfinite(float(at.experiment_rpm)):
                    continue
                se = max(float(at.experiment_rpm_se), 1.0)  # Settings.min_target_se
                err = math.hypot(se, noise / math.sqrt(float(at.model_beds)))
                z2.append(((float(at.model_rpm) - float(at.experiment_rpm)) / err) ** 2)
        # one parameter (the CED; the bulk density is fixed here)
        assert chi[f"{m}"] == pytest.approx(sum(z2) / (len(z2) - 1), rel=1e-9)


@pytest.mark.parametrize("rerun", [True, False])
def test_a_run_set_refused_for_its_drive_is_run_again_at_the_current_one(targets, rerun):
    """Round 1's moist runs are 40 rpm fast, so the search's own complete run
    sets fit the moist stages far better; with a drive tolerance too tight for
    :func:`combine` to take them as they stand (``combine_tol`` 1e-4), round 2
    runs each set's bed (CED, bulk density) at the current drive
    (``Settings.rerun_sets``) instead of the refitted optimum, and says so."""
    from sandcal.calibrate import summary

    a, b = _calls_after(targets, 0), _calls_after(targets, 1)
    sim = _ShiftedRounds(SIM, a, b, moist=40.0, dry=1.0)
    settings = Settings(
        verify_rounds=2, max_runs=300, tol_sigma=0.05, combine_tol=1e-4, rerun_sets=rerun
    )
    ds = calibrate(targets, sim, settings=settings)
    reruns = json.loads(ds.attrs["verify_set_reruns"])
    chi2 = json.loads(ds.attrs["verify_stage_chi2"])
    assert len(chi2) == 2
    early = {(c.ced, c.bulk_density) for c in sim.calls[:a] if c.mass > 0 and c.ced > 0}
    round2 = [c for c in sim.calls[b:] if c.mass > 0 and c.ced > 0]
    assert round2  # round 2 ran the moist points
    beds2 = {(c.ced, c.bulk_density) for c in round2}
    if not rerun:
        assert reruns == {} and not beds2 & early
        return
    assert reruns == {"2": [2], "4": [2]}
    # each moist bed of round 2 is a bed of the search's own runs, at round 2's drive
    assert beds2 <= early and len(beds2) == 2
    r2_periods = {c.period for c in sim.calls[b:] if c.mass > 0}
    assert {c.period for c in round2} <= r2_periods
    assert not {c.period for c in round2} & {c.period for c in sim.calls[:a] if c.ced > 0}
    # the reran beds fit, unshifted: each moist stage's chi-square falls from round 1's
    for m in ("2", "4"):
        assert chi2[1][m] < chi2[0][m] / 10
    assert "the 2 % bed in round 2, the 4 % bed in round 2" in summary(ds)
