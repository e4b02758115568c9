"""One tiny calibration through the real LAMMPS model (smoke preset)."""

import math

import numpy as np
import pytest

from sandcal.calibrate import Settings, calibrate
from sandcal.standin import Truth, make_targets

pytestmark = [pytest.mark.lammps, pytest.mark.slow]


def test_tiny_calibration_through_lammps(tmp_path):
    dem = pytest.importorskip("sandcal.dem")
    truth = Truth(period={400.0: 0.2}, t_stall={400.0: 3.0}, ced={0.0: 0.0, 2.0: 0.0})
    targets = make_targets(truth=truth, masses={0.0: (0.0, 10.0), 2.0: (0.0, 10.0)}, seed=0)
    # rpm of the rig's scale: no sand 290, dry 10 kg 150, moist 10 kg 110
    targets["baseline_ref_rpm"][:] = 290.0
    targets["pooled_rpm"].loc[dict(mass=0.0)] = 290.0
    targets["pooled_rpm"].loc[dict(moisture=0.0, mass=10.0)] = 150.0
    targets["pooled_rpm"].loc[dict(moisture=2.0, mass=10.0)] = 110.0
    targets["pooled_rpm_se"][:] = 8.0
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
    # the dry and moist points are matched within the tolerance plus the target error
    tol = ds.attrs["tolerance_rpm"]
    assert np.nanmax(np.abs(ds.difference.values)) < tol + 3 * 8.0
    # moist sand needs cohesion to turn slower at the same drive
    assert float(ds.ced.sel(moisture=2.0)) > 0
    assert float(ds.ced_se.sel(moisture=2.0)) > 0
    # a second call is served from the cache
    again = calibrate(targets, sim, cache=cache, settings=Settings(t_stall_guess=3.0, max_runs=16))
    assert again.attrs["n_simulations_new"] == 0
