"""One tiny calibration through the real LAMMPS model (smoke preset)."""

import math

import numpy as np
import pytest

from sandcal.calibrate import Settings, calibrate
from sandcal.standin import Truth, make_targets

pytestmark = [pytest.mark.lammps, pytest.mark.slow]


def tiny_targets():
    """One point (400 kPa), no sand / dry 10 kg / moist 10 kg at the rig's scale:
    no sand 290 rpm, dry 10 kg 150, moist 10 kg 110, each +- 8 rpm."""
    truth = Truth(period={400.0: 0.2}, t_stall={400.0: 3.0}, ced={0.0: 0.0, 2.0: 0.0})
    targets = make_targets(truth=truth, masses={0.0: (0.0, 10.0), 2.0: (0.0, 10.0)}, seed=0)
    targets["baseline_ref_rpm"][:] = 290.0
    targets["pooled_rpm"].loc[dict(mass=0.0)] = 290.0
    targets["pooled_rpm"].loc[dict(moisture=0.0, mass=10.0)] = 150.0
    targets["pooled_rpm"].loc[dict(moisture=2.0, mass=10.0)] = 110.0
    targets["pooled_rpm_se"][:] = 8.0
    return targets


def test_tiny_calibration_through_lammps(tmp_path):
    dem = pytest.importorskip("sandcal.dem")
    targets = tiny_targets()
    sim = dem.Simulator(preset="smoke", workdir=tmp_path / "dem")
    cache = tmp_path / "runs"
    ds = calibrate(targets, sim, cache=cache, settings=Settings(t_stall_guess=3.0, max_runs=16))
    assert ds.attrs["n_simulations_new"] <= 16
    assert ds.attrs["n_failed"] == 0, ds.attrs["failed_runs"]
    # stage 1: the no-sand DEM run turns at the baseline (its motor formula holds)
    nosand = float(ds.model_rpm.sel(moisture=0.0, mass=0.0, point=400.0))
    assert nosand == pytest.approx(290.0, abs=2.0)
    c = float(ds.friction_coefficient.sel(point=400.0))
    t = float(ds.t_stall.sel(point=400.0))
    assert float(ds.period.sel(point=400.0)) == pytest.approx(
        2 * math.pi * (1 / (290.0 * 2 * math.pi / 60) - c / t), rel=1e-6
    )
    # every point has a model value, and the sand loads the paddle: the dry 10 kg
    # point turns well below the no-sand one, as its target does. How close the
    # smoke model comes to the targets depends on the bed: over bed seeds 1-5 the
    # largest |model - target| was 46 / 87 / 56 / 102 / 46 rpm, the moist point
    # 56-102 rpm too fast on three beds, with the CED from 10 to 8,160 J/m^3
    # (benchmarks/bench_tiny_calibration_spread.py, 2026-12-21), so this
    # test does not bound it; the search's accuracy is tested against the
    # stand-in and, through LAMMPS, by test_self_consistency_lammps.py
    assert np.all(np.isfinite(ds.model_rpm.sel(point=400.0).values))
    dry = float(ds.model_rpm.sel(moisture=0.0, mass=10.0, point=400.0))
    assert dry < nosand - 3 * 8.0
    ced = float(ds.ced.sel(moisture=2.0))
    assert 0 <= ced and np.isfinite(ced)
    # a second call is served from the cache
    again = calibrate(targets, sim, cache=cache, settings=Settings(t_stall_guess=3.0, max_runs=16))
    assert again.attrs["n_simulations_new"] == 0
