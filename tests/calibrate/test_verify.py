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
