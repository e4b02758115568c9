"""Verification rounds: the table at the final parameters, not the closest run."""

import numpy as np
import pytest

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
    ds = calibrate(targets, SIM, settings=Settings(verify_rounds=2))
    drift = _sand_drift(ds)
    n_off = int((_sand_drift(plain) > 0).sum())
    # each round runs the points whose closest run was not at the parameters
    assert ds.attrs["n_simulations_new"] >= plain.attrs["n_simulations_new"] + n_off
    stages = [str(s) for s in ds.sim_stage.values]
    assert sum(s == "verify final" for s in stages) >= n_off
    # after the last round the parameters move only by the last runs' noise
    assert np.median(drift) < 0.5 * ds.attrs["dem_noise_rpm"]
    # the stand-in's response is smooth: verified or not, the same fit
    assert ds.attrs["rms_difference"] == pytest.approx(plain.attrs["rms_difference"], abs=3.0)


def test_a_verification_round_respects_the_run_budget(targets):
    plain = calibrate(targets, SIM)
    cap = plain.attrs["n_simulations_new"] + 2
    ds = calibrate(targets, SIM, settings=Settings(verify_rounds=2, max_runs=cap))
    assert ds.attrs["n_simulations_new"] == cap


def test_cli_option_reaches_the_settings(tmp_path, monkeypatch, capsys):
    import json

    import xarray as xr

    import sandcal.fit
    import sandcal.io.trendlines
    from sandcal.cli import main

    processed = tmp_path / "processed"
    processed.mkdir()
    (processed / "trendlines.nc").write_bytes(b"")
    tg = make_targets(SIM, seed=5)
    monkeypatch.setattr(sandcal.io.trendlines, "open_trendlines", lambda path: xr.Dataset())
    monkeypatch.setattr(sandcal.fit, "calibration_targets", lambda trend, points: tg)
    argv = ["calibrate", "--processed", str(processed), "--simulator", "standin", "--no-figures"]
    assert main([*argv, "--verify-rounds", "1"]) == 0
    ds = xr.open_dataset(processed / "calibration.nc")
    assert json.loads(ds.attrs["settings"])["verify_rounds"] == 1
    assert "verify final" in {str(s) for s in ds.sim_stage.values}
