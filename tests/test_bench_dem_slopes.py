"""bench_dem_slopes' bulk density held at the answer (no LAMMPS: a stand-in
calibration; the slopes themselves are tests/calibrate/test_dem_slopes.py's)."""

import pytest

from _bench import load_bench, unload
from sandcal.calibrate import Settings
from sandcal.calibrate.calibration import search
from sandcal.calibrate.dem_slopes import run_slopes
from sandcal.calibrate.surrogate import BULK_STEP
from sandcal.standin import StandIn, make_targets


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("bench_dem_slopes.py")
    yield mod
    unload(mod)


def test_held_bulk_density_is_the_answers_and_the_slopes_then_run(bench):
    s = Settings(calibrate_bulk=True, bulk_density={2.0: 1500.0, 4.0: 1450.0}, max_runs=400)
    st, _ = search(make_targets(StandIn(), seed=0), StandIn(), settings=s)
    answer = dict(st.theta.bulk)
    assert run_slopes(st) == {}  # calibrated: no slopes
    fixed = bench.held(st, [2.0])
    assert fixed == {2.0: BULK_STEP * round(answer[2.0] / BULK_STEP)}
    assert 2.0 not in st.theta.bulk and st.theta.bulk[4.0] == answer[4.0]
    assert st.settings.bulk_for(2.0) == fixed[2.0] and st.settings.bulk_for(4.0) == 1450.0
    rows = run_slopes(st)
    assert set(rows) == {2.0}  # 4 % keeps its calibrated bulk density: no slopes there
    n = sum(1 for k in st.active if k[0] == 2.0 and k[1] > 0)
    assert n // 2 < len(rows[2.0]) <= n  # a point whose stencil stalls on one side is left out
    assert all(g < 0 for g, _, _ in rows[2.0])  # the stand-in's paddle slows with the CED
