"""The error check's truth (no LAMMPS; its bootstrap and prequential error are
``sandcal.calibrate.uncertainty``'s, tested in ``tests/calibrate/test_error_draws.py``)."""

import pytest

from _bench import load_bench, unload


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("bench_error_check.py")
    yield mod
    unload(mod)


def test_truth_theta_flattens_to_every_calibrated_parameter(bench):
    ssc = load_bench("bench_self_consistency.py")
    try:
        truth = ssc.study_truth({2.0: 12000.0, 4.0: 21000.0}, bulk_factor=0.88)
    finally:
        unload(ssc)
    flat = bench.flat(bench.truth_theta(truth))
    assert flat[("ced", 2.0)] == 12000.0 and flat[("ced", 4.0)] == 21000.0
    assert ("ced", 0.0) not in flat  # fixed at 0, not a parameter
    assert flat[("bulk", 2.0)] == truth.bulk_density[2.0]  # the campaign's, 0.88 of the table
    assert ("bulk", 0.0) not in flat
    assert {k for k in flat if k[0] in ("t_stall", "period")} == {
        (n, p) for n in ("t_stall", "period") for p in truth.t_stall
    }
