"""benchmarks/bench_verify.py asks for the runs at exactly the final parameters
that the search itself would ask for (so they share its run cache)."""

from pathlib import Path

import numpy as np
import pytest

from _bench import load_bench, unload
from sandcal.calibrate import Settings
from sandcal.calibrate.calibration import search
from sandcal.calibrate.result import assemble
from sandcal.standin import StandIn, make_targets

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("bench_verify.py")
    yield mod
    unload(mod)


def test_requests_are_the_searchs_own_runs_at_the_final_parameters(bench):
    sim = StandIn()
    settings = Settings(
        bulk_density={0.0: 1550.0, 2.0: 1318.0, 4.0: 1290.0},
        calibrate_bulk=True,
        sand_contact={2.0: {"rolling_friction": 0.02}},
    )
    st, wall = search(make_targets(sim, seed=3), sim, settings=settings)
    ds = assemble(st, wall)
    reqs = bench.requests(ds)
    assert len(reqs) == 27  # the study's points with sand
    for params, tags, _ in reqs:
        ((mo, m, p),) = tags
        assert m > 0
        assert params == st.theta.params(mo, m, p, settings.seed, *settings.run_inputs(mo))
        assert params.sand == ((("rolling_friction", 0.02),) if mo == 2.0 else ())
    # the moist bulk densities are calibrated, and rounded as the search rounds them
    assert {r[0].bulk_density for r in reqs if next(iter(r[1]))[0] == 2.0} == {
        5.0 * round(st.theta.bulk[2.0] / 5.0)
    }


def test_model_config_runs_the_same_parameters_under_other_contact_settings(bench, tmp_path):
    """``--model-config`` changes the simulator's settings, and so its identity
    (every run key), and nothing else: the preset stays the calibration's."""
    import json

    import xarray as xr

    ds = xr.Dataset(attrs={"simulator_identity": json.dumps({"preset": "smoke"})})
    toml = tmp_path / "pair.toml"
    toml.write_text("[sand]\nrolling_friction = 0.02\nwall_friction = 0.2\n")
    plain = bench.simulator(ds, tmp_path)
    other = bench.simulator(ds, tmp_path, toml)
    assert plain.preset == other.preset == "smoke"
    assert other.cfg["sand"]["rolling_friction"] == 0.02
    assert other.cfg["sand"]["wall_friction"] == 0.2
    assert plain.cfg["sand"]["rolling_friction"] != 0.02
    assert plain.identity()["config_hash"] != other.identity()["config_hash"]
    assert {k: v for k, v in plain.cfg.items() if k != "sand"} == {
        k: v for k, v in other.cfg.items() if k != "sand"
    }


def test_cached_only_verifies_the_cached_points_and_runs_nothing(bench, tmp_path, monkeypatch):
    """``--cached-only`` (a verification round cut short): the points whose run
    at the final parameters is in the cache, no new run, and both figures over
    those points and the no-sand ones."""
    from sandcal.calibrate.runner import RunCache, Runner
    from sandcal.io.calibration import write_calibration

    class Preset(StandIn):
        preset = "standin"

    sim = Preset()
    st, wall = search(make_targets(sim, seed=3), sim, settings=Settings())
    ds = assemble(st, wall)
    processed = tmp_path / "processed"
    processed.mkdir()
    write_calibration(ds, processed / "calibration.nc")
    monkeypatch.setattr(bench, "simulator", lambda ds, processed, model_config=None: sim)
    cache = RunCache(processed / "cache" / "runs")
    done = list(Runner(sim, cache).run(bench.requests(ds)[:5], desc="a round cut short"))
    assert len(done) == 5
    res = bench.run(processed, cached_only=True)
    assert res["new_runs"] == 0 and res["cached_only"]
    assert len(res["points"]) == 5
    assert {(r["moisture"], r["mass_kg"], r["point_kPa"]) for r in res["points"]} == {
        sorted(r.tags)[0] for r in done
    }
    n_no_sand = int(np.isfinite(ds.difference.sel(mass=0.0).values).sum())
    assert res["verified"][2] == res["table"][2] == 5 + n_no_sand
    full = bench.run(processed)  # without the option every point runs
    assert len(full["points"]) == 27 and full["new_runs"] == 27 - 5
