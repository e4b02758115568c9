"""The errors' bootstrap check (``Settings.error_draws``, ``uncertainty.honest_errors``):
a stand-in calibration, whose surrogate is of the stand-in's own kind, no LAMMPS."""

import json
import math

import pytest

from sandcal.calibrate import Settings, calibrate
from sandcal.calibrate.calibration import search
from sandcal.calibrate.uncertainty import (
    bootstrap_errors,
    honest_errors,
    parameter_errors,
    prequential_error,
)
from sandcal.standin import StandIn, make_targets


def _state(noise_rpm=0.0, **kw):
    sim = StandIn(noise_rpm=noise_rpm)
    st, _wall = search(make_targets(StandIn(), seed=0), sim, settings=Settings(**kw))
    return st


@pytest.fixture(scope="module")
def state():
    return _state()


def test_bootstrap_takes_the_surrogate_error_per_moisture(state):
    # an error at one moisture only: its CED spreads, and every other parameter gets
    # the same draws as without it (the stages share only the drive, which the dry
    # and no-sand points set)
    moist = sorted(m for m in state.theta.ced if m > 0)
    assert len(moist) >= 2
    quiet = bootstrap_errors(state, state.theta, 12, {})
    one = bootstrap_errors(state, state.theta, 12, {moist[0]: 40.0})
    assert quiet[("ced", 0.0)] == 0.0
    assert one[("ced", moist[0])] > 2 * quiet[("ced", moist[0])] > 0
    for k in quiet:
        if k != ("ced", moist[0]):
            assert one[k] == pytest.approx(quiet[k], rel=1e-9, abs=1e-12)


def test_prequential_error_sees_the_runs_scatter():
    # the surrogate cannot predict a run's own noise: on a stand-in whose runs scatter
    # by 15 rpm, the error of the predictions of runs not yet seen is of that size,
    # and far above the noiseless stand-in's (the surrogate is of its kind)
    clean = prequential_error(_state())
    noisy = prequential_error(_state(noise_rpm=15.0))
    assert set(noisy) <= {2.0, 4.0, 0.0} and set(noisy) & {2.0, 4.0}
    for m, v in noisy.items():
        assert 5.0 < v < 60.0
        assert v > 2 * clean.get(m, 0.0)


def test_honest_errors_are_never_below_the_linear_ones(state):
    theta, se, _chi = parameter_errors(state)
    same, none = honest_errors(state, theta, se)  # error_draws 0: unchanged
    assert same == se and none == {}
    st = _state(error_draws=12)
    theta, se, _chi = parameter_errors(st)
    out, pre = honest_errors(st, theta, se)
    boot = bootstrap_errors(st, theta, 12, pre)
    assert set(out) == set(se)
    for k in se:
        assert out[k] == max(se[k], boot[k])


def test_calibration_records_the_surrogate_error_it_counted():
    sim = StandIn(noise_rpm=10.0)
    ds = calibrate(make_targets(StandIn(), seed=0), sim, settings=Settings(error_draws=8))
    pre = json.loads(ds.attrs["surrogate_error_rpm"])
    assert pre and all(math.isfinite(v) and v > 0 for v in pre.values())
    assert json.loads(ds.attrs["settings"])["error_draws"] == 8


def test_cli_error_draws(standin_cli, capsys):
    from sandcal.cli import main

    processed, argv = standin_cli
    assert main([*argv, "--error-draws", "1"]) == 2
    err = capsys.readouterr().err
    assert "--error-draws must be 0 or at least 2" in err and "Traceback" not in err
    assert main([*argv, "--error-draws", "6", "--verify-rounds", "0"]) == 0
    import xarray as xr

    with xr.open_dataset(processed / "calibration.nc") as ds:
        assert json.loads(ds.attrs["settings"])["error_draws"] == 6
        assert json.loads(ds.attrs["surrogate_error_rpm"])
