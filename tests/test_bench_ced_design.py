"""The CED design check's bound against its formula, and its gradients on a
stand-in surrogate whose slopes are known (no LAMMPS, no replay)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from _bench import load_bench, unload


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("bench_ced_design.py")
    yield mod
    unload(mod)


class Linear:
    """rpm = 200 - a CED + b (bulk - 1000), 0 below *stall_ced* (a jump)."""

    def __init__(self, a=1e-3, b=0.05, stall_ced=math.inf):
        self.a, self.b, self.stall_ced = a, b, stall_ced

    def rpm(self, group, mass, ced, period, t_stall, point, bulk=0.0):
        if ced >= self.stall_ced:
            return 0.0
        return 200.0 - self.a * ced + self.b * (bulk - 1000.0)


def _theta(ced):
    return SimpleNamespace(ced={2.0: ced}, bulk={2.0: 1100.0}, period={300.0: 0.26},
                           t_stall={300.0: 2.0})  # fmt: skip


def test_gradient_is_the_surrogate_slope_and_one_sided_at_zero_ced(bench):
    g = bench.gradient(Linear(), _theta(12000.0), 2.0, 7.5, 300.0, 600.0, 11.0)
    assert g == pytest.approx([-1e-3, 0.05], rel=1e-9)
    g0 = bench.gradient(Linear(), _theta(0.0), 2.0, 7.5, 300.0, 500.0, 11.0)
    assert g0[0] == pytest.approx(-1e-3, rel=1e-9)  # (rpm(500) - rpm(0)) / 500


def test_a_step_across_a_stall_carries_no_gradient(bench):
    g = bench.gradient(Linear(stall_ced=12300.0), _theta(12000.0), 2.0, 7.5, 300.0, 600.0, 11.0)
    assert math.isnan(g[0])  # one side turns, the other stalls: a jump, not a slope
    assert g[1] == pytest.approx(0.05, rel=1e-9)  # the bulk steps stay on the turning side


def test_a_point_with_a_step_across_a_stall_is_left_out_whole_in_two_parameters(bench):
    sigma, prior = 8.2, 50.0
    good = [(np.array([2e-3, 0.3]), 6.0, 2), (np.array([1e-3, -0.2]), 8.0, 2)]
    jumped = (np.array([math.nan, 0.4]), 7.0, 2)  # its CED step straddles a stall
    # two parameters: the bulk component alone must not sharpen the CED
    assert bench.ced_se(good + [jumped], sigma, None, prior) == pytest.approx(
        bench.ced_se(good, sigma, None, prior), rel=1e-12
    )
    # the bulk step straddles: out of the 2-D bound, but its CED slope counts in 1-D
    half = (np.array([5e-4, math.nan]), 7.0, 2)
    assert bench.ced_se(good + [half], sigma, None, prior) == pytest.approx(
        bench.ced_se(good, sigma, None, prior), rel=1e-12
    )
    want = 1.0 / math.sqrt(sum(g[0] ** 2 / (se**2 + sigma**2 / 2) for g, se, _ in good + [half]))
    assert bench.ced_se(good + [half], sigma, None, None) == pytest.approx(want, rel=1e-12)


def test_bound_with_the_bulk_density_known_is_sigma_over_root_sum_of_slopes(bench):
    a = np.array([2e-3, 1e-3, 5e-4])
    se = np.array([6.0, 8.0, 10.0])
    rows = [(np.array([ai, 0.3]), si, 2) for ai, si in zip(a, se, strict=True)]
    sigma = 8.2
    want = 1.0 / math.sqrt(np.sum(a**2 / (se**2 + sigma**2 / 2)))
    assert bench.ced_se(rows, sigma, None, None) == pytest.approx(want, rel=1e-12)
    want4 = 1.0 / math.sqrt(np.sum(a**2 / (se**2 + sigma**2 / 4)))
    assert bench.ced_se(rows, sigma, 4, None) == pytest.approx(want4, rel=1e-12)
    want0 = 1.0 / math.sqrt(np.sum(a**2 / se**2))  # no DEM noise: the lab's error only
    assert bench.ced_se(rows, sigma, 0, None) == pytest.approx(want0, rel=1e-12)


def test_bound_with_a_bulk_prior_is_the_inverse_fisher_matrix(bench):
    g = [np.array([2e-3, 0.4]), np.array([1e-3, 0.1]), np.array([-5e-4, 0.3])]
    se, sigma, prior = 7.0, 8.2, 110.0
    var = se**2 + sigma**2
    saa = sum(x[0] ** 2 for x in g) / var
    sab = sum(x[0] * x[1] for x in g) / var
    sbb = sum(x[1] ** 2 for x in g) / var + 1 / prior**2
    want = math.sqrt(sbb / (saa * sbb - sab**2))
    got = bench.ced_se([(x, se, 1) for x in g], sigma, None, prior)
    assert got == pytest.approx(want, rel=1e-10)
    # the bed height left free can only widen the CED's error
    assert got > bench.ced_se([(x, se, 1) for x in g], sigma, None, None)


def test_no_slope_gives_no_bound(bench):
    rows = [(np.array([0.0, 0.2]), 6.0, 1)] * 3
    assert bench.ced_se(rows, 8.2, 1, None) == math.inf
