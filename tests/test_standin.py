import math

import numpy as np
import pytest

from sandcal.seam import SimParams
from sandcal.standin import DEFAULT_TRUTH, StandIn, make_targets


def test_no_sand_speed_is_the_motor_formula():
    sim = StandIn(friction=0.03)
    p = SimParams(0.0, 0.0, period=0.2, t_stall=8.0)
    w0 = 2 * math.pi / 0.2
    expected = w0 / (1 + 0.03 * w0 / 8.0) * 60 / (2 * math.pi)
    assert sim(p).rpm == pytest.approx(expected, rel=1e-12)
    assert sim(p).sand_torque == pytest.approx(0.0, abs=1e-12)


def test_torque_balance_and_reported_sand_torque_are_consistent():
    sim = StandIn()
    p = SimParams(10.0, 3000.0, period=0.2, t_stall=8.0, seed=3)
    r = sim(p)
    w = r.rpm * 2 * math.pi / 60
    w0 = 2 * math.pi / 0.2
    assert r.motor_torque == pytest.approx(8.0 * (1 - w / w0))
    assert r.friction_torque == pytest.approx(sim.friction * w)
    assert r.sand_torque == pytest.approx(r.motor_torque - r.friction_torque)
    # the noise-free speed solves T_m - c w = T_s(w)
    wt = sim.steady_omega(p)
    assert 8.0 * (1 - wt / w0) - sim.friction * wt == pytest.approx(
        sim.sand_torque(10.0, 3000.0, wt)
    )


def test_monotone_in_every_input():
    sim = StandIn()
    base = dict(mass=10.0, ced=2000.0, period=0.2, t_stall=8.0)
    r0 = sim.steady_rpm(SimParams(**base))
    assert sim.steady_rpm(SimParams(**{**base, "mass": 11.0})) < r0
    assert sim.steady_rpm(SimParams(**{**base, "ced": 4000.0})) < r0
    assert sim.steady_rpm(SimParams(**{**base, "t_stall": 9.0})) > r0
    assert sim.steady_rpm(SimParams(**{**base, "period": 0.18})) > r0


def test_stall_when_static_torque_exceeds_stall_torque():
    sim = StandIn()
    t_static = sim.static_torque(15.0, 0.0)
    assert sim(SimParams(15.0, 0.0, 0.2, t_static * 0.99)).rpm == 0.0
    assert sim(SimParams(15.0, 0.0, 0.2, t_static * 1.2)).rpm > 0.0


def test_noise_is_fixed_by_seed_and_has_the_stated_size():
    sim = StandIn(noise_rpm=3.0)
    p = SimParams(10.0, 0.0, 0.2, 8.0, seed=1)
    assert sim(p).rpm == sim(p).rpm
    draws = np.array([sim(SimParams(10.0, 0.0, 0.2, 8.0, seed=s)).rpm for s in range(400)])
    assert draws.std() == pytest.approx(3.0, rel=0.15)
    assert draws.mean() == pytest.approx(sim.steady_rpm(p), abs=0.6)


def test_targets_have_the_calibration_targets_schema():
    t = make_targets()
    for name, dims in {
        "rpm": ("moisture", "mass", "point", "run"),
        "rpm_se": ("moisture", "mass", "point", "run"),
        "rpm_raw": ("moisture", "mass", "point", "run"),
        "pooled_rpm": ("moisture", "mass", "point"),
        "pooled_rpm_se": ("moisture", "mass", "point"),
        "baseline_rpm": ("moisture", "point", "run"),
        "baseline_rpm_se": ("moisture", "point", "run"),
        "baseline_ref_rpm": ("point",),
        "baseline_ref_rpm_se": ("point",),
        "valid": ("moisture", "mass", "point", "run"),
    }.items():
        assert t[name].dims == dims
    # the pooled reference baseline is the true no-sand speed
    sim = StandIn()
    p = 400.0
    true = sim.steady_rpm(SimParams(0, 0, DEFAULT_TRUTH.period[p], DEFAULT_TRUTH.t_stall[p]))
    assert float(t.baseline_ref_rpm.sel(point=p)) == pytest.approx(true)
    # the report's selection: 15 kg only dry, 7.5 kg only wet
    assert np.isnan(t.pooled_rpm.sel(moisture=2.0, mass=15.0)).all()
    assert np.isfinite(t.pooled_rpm.sel(moisture=0.0, mass=15.0)).all()
