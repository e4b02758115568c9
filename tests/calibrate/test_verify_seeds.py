"""Verification on several bed seeds at the points in contact (Settings.verify_seeds)."""

import math

import numpy as np
import pytest

from sandcal.calibrate import Settings, assemble, summary
from sandcal.calibrate.calibration import search
from sandcal.standin import StandIn, make_targets

SIM = StandIn()


@pytest.fixture(scope="module")
def runs():
    targets = make_targets(SIM, seed=5)
    settings = Settings(verify_rounds=2, verify_seeds=3, max_runs=300)
    st, wall = search(targets, SIM, settings=settings)
    return st, assemble(st, wall, None)


def test_points_in_contact_are_the_mean_over_their_bed_seeds(runs):
    st, ds = runs
    beds = ds.model_beds.values
    assert np.nanmax(beds) == 3  # some points were run on 3 beds
    keys = list(ds.sim_key.values)
    rpm = dict(zip(keys, ds.sim_rpm.values, strict=True))
    checked = 0
    for key in sorted(st.active):
        if key[1] <= 0:
            continue
        group, drift = st.seed_runs(key)
        cell = dict(moisture=key[0], mass=key[1], point=key[2])
        n = int(ds.model_beds.sel(**cell))
        assert n == len(group) and drift == 0.0
        # the bed seeds are the calibration's seed and the next ones, all else equal
        assert sorted(r.params.seed for r in group) == list(range(1, n + 1))
        assert len({(r.params.period, r.params.ced, r.params.bulk_density) for r in group}) == 1
        mean = np.mean([rpm[r.key] for r in group])
        assert float(ds.model_rpm.sel(**cell)) == pytest.approx(mean, rel=1e-12)
        # several beds exactly where the surrogate puts the point in contact
        free = st.problem.base[key[2]]
        lo, hi = st.settings.seed_band
        in_band = lo * free <= st.predict(key, group[0].params) <= hi * free
        assert (n == 3) == in_band
        checked += n > 1
    assert checked > 0
    assert "are the mean over 3 bed seeds" in summary(ds)


def test_a_mean_over_beds_is_weighed_by_the_noise_of_a_mean(runs):
    st, _ = runs
    _, _, sig = st.weights()
    for t in st.problem.targets:
        key = (t.moisture, t.mass, t.point)
        if key not in st.active:
            continue
        n = max(len(st.seed_runs(key)[0]), 1)
        assert sig[key] == pytest.approx(math.hypot(t.se, st.sigma / math.sqrt(n)))


def test_the_seed_replicates_enter_the_dem_noise(runs):
    st, _ = runs
    seeds = [r for r in st.records() if r.stage == "verify seeds"]
    assert seeds and all(r.replicate_of in st.runner.records for r in seeds)
    reps = [r for r in st.records() if r.replicate_of]  # with the search's own replicate
    diffs = [(r.result.rpm - st.runner.records[r.replicate_of].result.rpm) ** 2 / 2 for r in reps]
    assert st.sigma >= math.sqrt(np.mean(diffs)) - 1e-9


def test_one_seed_runs_no_replicates():
    targets = make_targets(SIM, seed=5)
    st, _ = search(targets, SIM, settings=Settings(verify_rounds=1, max_runs=300))
    assert not [r for r in st.records() if r.stage == "verify seeds"]
    assert all(len(st.seed_runs(k)[0]) <= 1 for k in st.active)


def test_cli_verify_seeds_reaches_the_settings(standin_cli):
    import json

    import xarray as xr

    from sandcal.cli import main

    processed, argv = standin_cli
    assert main([*argv, "--no-figures", "--verify-seeds", "3"]) == 0
    ds = xr.open_dataset(processed / "calibration.nc")
    assert json.loads(ds.attrs["settings"])["verify_seeds"] == 3
    assert ds.model_beds.attrs["units"] == "1"
    assert "verify seeds" in {str(s) for s in ds.sim_stage.values}


def test_cli_refuses_fewer_than_one_seed(standin_cli, capsys):
    from sandcal.cli import main

    _, argv = standin_cli
    assert main([*argv, "--verify-seeds", "0"]) == 2
    err = capsys.readouterr().err
    assert "--verify-seeds must be at least 1" in err and "Traceback" not in err
