"""A multi-fidelity calibration through the real LAMMPS model: a `smoke`
search corrected by one run of a finer bed (8 mm spheres instead of 10 mm)."""

import math

import pytest

from sandcal.calibrate import Settings
from sandcal.calibrate.calibration import search
from sandcal.calibrate.multifidelity import multifidelity
from sandcal.calibrate.settings import omega
from sandcal.standin import Truth, make_targets

pytestmark = [pytest.mark.lammps, pytest.mark.slow]


def test_a_finer_bed_corrects_a_smoke_calibration(tmp_path):
    dem = pytest.importorskip("sandcal.dem")
    truth = Truth(period={400.0: 0.2}, t_stall={400.0: 3.0}, ced={0.0: 0.0})
    targets = make_targets(truth=truth, masses={0.0: (0.0, 10.0)}, seed=0)
    targets["baseline_ref_rpm"][:] = 290.0
    targets["pooled_rpm"].loc[dict(mass=0.0)] = 290.0
    targets["pooled_rpm"].loc[dict(moisture=0.0, mass=10.0)] = 150.0
    targets["pooled_rpm_se"][:] = 8.0
    coarse = dem.Simulator(preset="smoke", workdir=tmp_path / "dem")
    fine = dem.Simulator(
        preset="smoke", config={"sand": {"radius": 0.008}}, workdir=tmp_path / "dem"
    )
    assert coarse.identity() != fine.identity()
    cache = tmp_path / "runs"
    settings = Settings(t_stall_guess=3.0, max_runs=16)
    st, _ = search(targets, coarse, cache=cache, settings=settings)
    ds = multifidelity(st, fine, cache=cache, settings=Settings(t_stall_guess=3.0, max_runs=1))
    assert ds.attrs["n_simulations_new"] == 1
    assert ds.attrs["n_failed"] == 0, ds.attrs["failed_runs"]
    # the one fine run is the model value at its point, and its factor is the
    # log-ratio of its sand torque to the coarse surrogate's at its speed
    i = [str(s).startswith("fine correction") for s in ds.sim_stage.values].index(True)
    assert str(ds.model_sim_key.sel(moisture=0.0, mass=10.0, point=400.0).values) == str(
        ds.sim_key.values[i]
    )
    rpm, torque = float(ds.sim_rpm.values[i]), float(ds.sim_sand_torque.values[i])
    bulk = float(ds.sim_bulk_density.values[i])
    expected = math.log(torque / st.S.torque(0.0, 10.0, 0.0, omega(rpm), bulk))
    r = float(__import__("json").loads(ds.attrs["fine_log_ratio"])["0:10"])
    assert r == pytest.approx(expected, rel=1e-9)
    # a bed that resists less (r < 0) needs a weaker motor for the same rpm, and v.v.
    dt = float(ds.t_stall.sel(point=400.0)) - st.theta.t_stall[400.0]
    assert dt * r > 0
    # the no-sand point keeps its formula: the corrected model still turns at the baseline
    assert float(ds.model_rpm.sel(moisture=0.0, mass=0.0, point=400.0)) == pytest.approx(
        290.0, abs=2.0
    )
