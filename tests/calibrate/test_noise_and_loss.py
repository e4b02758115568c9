"""The DEM noise floor and the robust loss of stage 3, against their formulas."""

import math

import pytest

from sandcal.calibrate.runner import Record, make_params
from sandcal.calibrate.search import dem_noise
from sandcal.calibrate.settings import BED_SCATTER_RPM, Settings, soft_l1
from sandcal.seam import SimResult


def test_soft_l1_is_quadratic_near_zero_and_linear_far_out():
    c = 2.0
    for z in (0.0, 0.3, -1.0, 2.5, -7.0, 40.0):
        assert soft_l1(z, c) == pytest.approx(2 * c * c * (math.sqrt(1 + (z / c) ** 2) - 1))
    assert soft_l1(0.1, c) == pytest.approx(0.01, rel=1e-3)  # z^2 for |z| << c
    # far out it grows like 2 c |z|: a jumped point of 40 se weighs 160, not 1600
    assert soft_l1(40.0, c) == pytest.approx(2 * c * 40.0 - 2 * c * c, rel=2e-3)
    assert soft_l1(3.0, 0.0) == 9.0  # c = 0: plain least squares


def _rec(key, rpm, se, seed=1, replicate_of=""):
    p = make_params(10.0, 0.0, 0.2, 3.0, seed=seed, bulk_density=1550.0)
    res = SimResult(status="ok", rpm=rpm, rpm_se=se, steady=True)
    return Record(key, p, res, cached=False, stage="t", replicate_of=replicate_of)


def test_dem_noise_is_at_least_the_bed_to_bed_scatter():
    recs = [_rec("a", 200.0, 2.0), _rec("b", 150.0, 3.0), _rec("c", 204.0, 2.5, 2, "a")]
    # runs' se median 2.5; replicate scatter sqrt((204 - 200)^2 / 2) = 2.83
    assert dem_noise(recs, Settings()) == pytest.approx(math.sqrt(8.0))
    s = Settings(bed_scatter_rpm=BED_SCATTER_RPM["fast"])
    assert dem_noise(recs, s) == BED_SCATTER_RPM["fast"]


def test_pooled_noise_weighs_replicates_and_bed_scatter_by_their_dof():
    from dataclasses import replace

    from sandcal.calibrate.settings import BED_SCATTER_DOF

    # one replicate pair 21.2 rpm apart (the fast demo's), runs' se 4.5-7
    recs = [_rec("a", 200.5, 7.0), _rec("b", 150.0, 4.5), _rec("c", 221.7, 4.5, 2, "a")]
    s = Settings(bed_scatter_rpm=8.1)
    assert dem_noise(recs, s) == pytest.approx(21.2 / math.sqrt(2))  # the larger
    pooled = math.sqrt((21.2**2 / 2 + BED_SCATTER_DOF * 8.1**2) / (1 + BED_SCATTER_DOF))
    assert dem_noise(recs, replace(s, pool_noise=True)) == pytest.approx(pooled)
    assert 8.1 < pooled < 21.2 / math.sqrt(2)
    # no replicate: the bed scatter itself; never below the runs' own errors
    assert dem_noise(recs[:2], replace(s, pool_noise=True)) == pytest.approx(8.1)
    big = [_rec("a", 200.0, 12.0), _rec("b", 150.0, 12.0)]
    assert dem_noise(big, replace(s, pool_noise=True)) == pytest.approx(12.0)


def test_friction_does_not_depend_on_the_order_of_the_runs():
    """The records come in cache-key order, which changes with the model code's
    hash: the friction per point must be the same in any order (the median)."""
    import random

    from sandcal.calibrate.search import friction

    recs = []
    for i, (per, t, rpm) in enumerate(((0.2, 3.0, 290.0), (0.19, 3.1, 305.0), (0.21, 2.9, 276.0))):
        p = make_params(0.0, 0.0, per, t)
        res = SimResult(status="ok", rpm=rpm, rpm_se=0.0, steady=True, friction_torque=0.02)
        recs.append(Record(f"k{i}", p, res, cached=False, stage="t", tags={(0.0, 0.0, 400.0)}))
    w = [rpm * 2 * math.pi / 60 for _, _, rpm in ((0, 0, 290.0), (0, 0, 305.0), (0, 0, 276.0))]
    cs = sorted(
        t * (1 / wi - per / (2 * math.pi))
        for (per, t), wi in zip(((0.2, 3.0), (0.19, 3.1), (0.21, 2.9)), w, strict=True)
    )
    first = friction(recs, None)
    assert first[400.0] == pytest.approx(cs[1])  # the median of the three
    for seed in range(5):
        random.Random(seed).shuffle(recs)
        assert friction(recs, None) == first
