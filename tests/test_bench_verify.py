"""benchmarks/bench_verify.py asks for the runs at exactly the final parameters
that the search itself would ask for (so they share its run cache)."""

from pathlib import Path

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
    settings = Settings(bulk_density={0.0: 1550.0, 2.0: 1318.0, 4.0: 1290.0}, calibrate_bulk=True)
    st, wall = search(make_targets(sim, seed=3), sim, settings=settings)
    ds = assemble(st, wall)
    reqs = bench.requests(ds)
    assert len(reqs) == 27  # the study's points with sand
    for params, tags, _ in reqs:
        ((mo, m, p),) = tags
        assert m > 0
        assert params == st.theta.params(mo, m, p, settings.seed, settings.bulk_for(mo))
    # the moist bulk densities are calibrated, and rounded as the search rounds them
    assert {r[0].bulk_density for r in reqs if next(iter(r[1]))[0] == 2.0} == {
        5.0 * round(st.theta.bulk[2.0] / 5.0)
    }
