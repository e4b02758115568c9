"""The steady-state rule on synthetic series (pure Python, no LAMMPS)."""

import numpy as np
import pytest

from sandcal.dem.config import (
    bed_depth,
    cohesion_scale,
    impeller_density,
    impeller_spheres,
    n_particles,
    particle_density,
    particle_mass,
    rayleigh_time,
    resolve,
    rolling_stiffness,
    timestep,
)
from sandcal.dem.deck import cohesion_table
from sandcal.dem.steady import (
    SteadyRule,
    autocorrelation_time,
    batch_means,
    correlation_check,
    steady_state,
    window_test,
)
from sandcal.errors import InputError

RULE = SteadyRule(t_discard=0.4, batch=0.05, window=4, k=2.0, rtol=0.0, atol=0.0)


def _series(f, t_end=2.0, dt=0.002, noise=0.0, seed=0):
    t = np.arange(1, int(round(t_end / dt)) + 1) * dt
    rng = np.random.default_rng(seed)
    return t, f(t) + noise * rng.standard_normal(t.size)


def test_batch_means_align_to_time_zero():
    t, y = _series(lambda t: t)  # samples at 0.002 ... 2.0
    b = batch_means(t, y, 0.4, 0.05)
    assert b.size == 32  # (2.0 - 0.4) / 0.05 complete batches
    # batch (0.4, 0.45] holds the samples 0.402 ... 0.45, mean 0.426
    assert b[0] == pytest.approx(0.426)


def test_constant_noisy_series_is_steady_with_honest_se():
    runs = [
        steady_state(*_series(lambda t: np.full_like(t, 200.0), noise=5.0, seed=s), RULE)
        for s in range(200)
    ]
    # window means differ by more than 2 SE (t distribution, 6 dof) in ~9 % of runs
    assert np.mean([r.steady for r in runs]) > 0.85
    means = np.array([r.mean for r in runs])
    # 8 batches of 25 independent samples: SE of the mean = 5 / sqrt(200)
    assert means.std() == pytest.approx(5.0 / np.sqrt(200), rel=0.15)
    assert np.mean([r.se for r in runs]) == pytest.approx(5.0 / np.sqrt(200), rel=0.15)


def test_drifting_series_is_not_steady():
    runs = [
        steady_state(*_series(lambda t: 100.0 + 20.0 * t, noise=5.0, seed=s), RULE)
        for s in range(100)
    ]
    assert np.mean([r.steady for r in runs]) < 0.05


def test_spin_up_becomes_steady_only_after_transient():
    f = lambda t: 300.0 * (1.0 - np.exp(-t / 0.3))  # noqa: E731
    t, y = _series(f, t_end=0.8, noise=0.5)
    assert not steady_state(t, y, RULE).steady
    t, y = _series(f, t_end=4.0, noise=0.5)
    ss = steady_state(t, y, RULE)
    assert ss.steady and ss.mean == pytest.approx(300.0, abs=1.0)


def test_noise_free_series_use_the_tolerances():
    t, y = _series(lambda t: np.zeros_like(t))  # a stalled paddle
    ss = steady_state(t, y, RULE)
    assert ss.steady and ss.mean == 0.0 and ss.se == 0.0
    # a noise-free step of 0.5 rpm between the windows: drift beyond k SE ...
    t, y = _series(lambda t: 100.0 + 0.5 * (t > 1.8 + 1e-9))
    assert not steady_state(t, y, RULE).steady
    # ... but within 0.5 rpm, which does not matter
    assert steady_state(t, y, SteadyRule(0.4, 0.05, 4, atol=0.6)).steady


def test_window_test_needs_two_windows():
    ok, diff, tol = window_test(np.ones(7), RULE)
    assert not ok and np.isnan(diff)


def test_rayleigh_time_of_the_report_particles():
    # T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766), G = E / 2(1 + nu)
    g = 1e7 / 2.6
    expect = np.pi * 0.003 * np.sqrt(2700 / g) / (0.1631 * 0.3 + 0.8766)
    assert rayleigh_time(0.003, 2700, 1e7, 0.3) == pytest.approx(expect)
    assert expect == pytest.approx(2.70e-4, rel=0.01)
    dt, frac = timestep(resolve("r3mm"))
    assert frac == pytest.approx(0.10) and dt == pytest.approx(0.1 * expect)
    dt, frac = timestep(resolve("r3mm", {"numerics": {"timestep": 5e-6}}))
    assert dt == 5e-6 and frac == pytest.approx(5e-6 / expect)


def test_rolling_stiffness_matches_epsd2_kt():
    # k_t = 8 G* sqrt(R* delta), G* = G / 2(2 - nu), R* = R/2
    g_eff = 1e7 / 2.6 / (2 * 1.7)
    assert rolling_stiffness(0.003, 1e7, 0.3, 5e-6) == pytest.approx(
        8 * g_eff * np.sqrt(0.0015 * 5e-6)
    )


def test_particle_density_from_bulk_density_and_bed_depth():
    area = np.pi * 0.2275**2
    for preset in ("r3mm", "fast", "smoke"):
        cfg = resolve(preset)
        phi, bulk = cfg["sand"]["packing_fraction"], cfg["sand"]["bulk_density"]
        r = cfg["sand"]["radius"]
        # rho_p = rho_bulk / phi, so that N spheres of mass m stand m / (rho_bulk A) high
        assert particle_density(cfg) == pytest.approx(bulk / phi)
        mp = bulk / phi * 4 / 3 * np.pi * r**3
        assert particle_mass(cfg) == pytest.approx(mp)
        assert n_particles(10.0, cfg) == round(10.0 / mp)
        assert bed_depth(10.0, cfg) == pytest.approx(10.0 / (bulk * area))
        # a run's bulk density (moist sand bulks) overrides the default
        assert particle_density(cfg, 1300.0) == pytest.approx(1300.0 / phi)
        assert bed_depth(7.5, cfg, 1300.0) == pytest.approx(7.5 / (1300.0 * area))
        assert n_particles(7.5, cfg, 1300.0) > n_particles(7.5, cfg)
    # the bed height does not depend on the sphere size
    depths = {p: bed_depth(10.0, resolve(p), 1400.0) for p in ("r3mm", "fast", "smoke")}
    assert len(set(np.round(list(depths.values()), 12))) == 1
    # no bulk density anywhere: the solid density, and depth at its packing
    cfg = resolve("r3mm", {"sand": {"bulk_density": 0.0}})
    assert particle_density(cfg) == 2700.0
    assert bed_depth(7.5, cfg) == pytest.approx(
        7.5 / (2700 * cfg["sand"]["packing_fraction"] * area)
    )


def test_cohesion_scale_keeps_the_bond_number():
    # Bond ~ F_coh / W ~ CED r^2 / (rho g r^3): CED' = CED r / r_ref keeps it
    for preset in ("r3mm", "fast", "smoke"):
        cfg = resolve(preset)
        r = cfg["sand"]["radius"]
        assert cohesion_scale(cfg) == pytest.approx(r / 0.003)
        bond = CED_TEST * cohesion_scale(cfg) * r**2 / (r**3)
        assert bond == pytest.approx(CED_TEST / 0.003)


CED_TEST = 5000.0


def test_impeller_geometry_and_inertia():
    cfg = resolve("r3mm")
    sph = impeller_spheres(cfg)
    x, y, z, r = sph.T
    assert abs(x.sum()) < 1e-12 and np.all(y == 0)  # centre of mass on the axis
    paddle = r == cfg["impeller"]["sphere_radius"]
    assert (x[paddle] + r[paddle]).max() == pytest.approx(0.135)
    assert (z[paddle] - r[paddle]).min() == pytest.approx(cfg["impeller"]["clearance"])
    assert (z[paddle] + r[paddle]).max() == pytest.approx(0.030 + 0.0213)
    rho = impeller_density(sph, 8.27e-4)
    vol = 4 / 3 * np.pi * r**3
    assert np.sum(rho * vol * (x**2 + y**2 + 0.4 * r**2)) == pytest.approx(8.27e-4)


def _ar1(phi: float, n: int, seed: int = 0) -> np.ndarray:
    """AR(1) noise y_i = phi y_(i-1) + e_i with unit innovations."""
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -phi], np.random.default_rng(seed).standard_normal(n))


@pytest.mark.parametrize("phi", [0.0, 0.5, 0.8, 0.9])
def test_autocorrelation_time_of_ar1_noise_is_its_formula(phi):
    # tau = dt (1 + 2 sum_k phi^k) = dt (1 + phi) / (1 - phi)
    dt = 0.002
    tau = autocorrelation_time(_ar1(phi, 100_000, seed=3), dt)
    assert tau == pytest.approx(dt * (1 + phi) / (1 - phi), rel=0.08)
    assert np.isnan(autocorrelation_time(np.full(100, 7.0), dt))
    assert np.isnan(autocorrelation_time(np.arange(10.0), dt))


def test_correlation_check_gives_the_standard_error_of_the_window_mean():
    """Over the last 2W batches, the autocorrelation time gives the standard
    error of their mean: for AR(1) noise sd_e / (1 - phi) / sqrt(N) (the
    long-run standard deviation over the samples of the window)."""
    phi, dt = 0.8, 0.002
    rule = SteadyRule(t_discard=0.0, batch=4.0, window=4)
    t = np.arange(1, 20_001) * dt  # 40 s: 10 batches, the last 8 used
    y = 100.0 + _ar1(phi, t.size, seed=5)
    tau, se = correlation_check(t, y, rule)
    n = np.sum(t > t[-1] - 2 * rule.window * rule.batch)
    assert n == 16_000
    assert tau == pytest.approx(dt * (1 + phi) / (1 - phi), rel=0.1)
    assert se == pytest.approx(1.0 / (1 - phi) / np.sqrt(n), rel=0.1)
    # fewer samples than a batch after the transient: nothing to say
    assert all(np.isnan(correlation_check(t[:10], y[:10], rule)))


def test_cohesion_table_is_sjkr2():
    text = cohesion_table(9000.0, 0.003, 0.003, n=11)
    rows = np.array([[float(v) for v in ln.split()] for ln in text.splitlines()[6:]])
    r, f = rows[:, 1], rows[:, 3]
    assert f[-1] == 0.0 and r[-1] == pytest.approx(0.006)
    assert np.allclose(f, -9000 * 2 * np.pi * 0.003 * (0.006 - r))


def test_cohesion_table_with_a_reach_counts_the_overlap_from_the_rupture_distance():
    plain = cohesion_table(9000.0, 0.003, 0.003, n=11)
    assert cohesion_table(9000.0, 0.003, 0.003, n=11, reach=0.0) == plain
    text = cohesion_table(9000.0, 0.003, 0.003, n=11, reach=0.1)
    rows = np.array([[float(v) for v in ln.split()] for ln in text.splitlines()[7:]])
    r, e, f = rows[:, 1], rows[:, 2], rows[:, 3]
    s_c = 0.1 * 0.003
    assert r[-1] == pytest.approx(0.006 + s_c) and f[-1] == 0.0
    assert np.allclose(f, -9000 * 2 * np.pi * 0.003 * (0.006 + s_c - r))
    assert np.allclose(e, -9000 * np.pi * 0.003 * (0.006 + s_c - r) ** 2)
    with pytest.raises(ValueError, match="reach"):
        cohesion_table(9000.0, 0.003, 0.003, reach=-0.1)


def test_bad_config_is_an_input_error():
    with pytest.raises(InputError, match="unknown configuration key 'sand.radiuss'"):
        resolve("fast", {"sand": {"radiuss": 0.003}})
    with pytest.raises(InputError, match="unknown preset"):
        resolve("huge")
    with pytest.raises(InputError, match="must be positive"):
        resolve("fast", {"sand": {"radius": -1.0}})
    with pytest.raises(InputError, match="'numerics.neighbor' must be"):
        resolve("fast", {"numerics": {"neighbor": "nsq"}})
    with pytest.raises(InputError, match="'sand.cohesion_reach' must be in"):
        resolve("fast", {"sand": {"cohesion_reach": -0.1}})
    with pytest.raises(InputError, match="'steady.se_target' must be >= 0"):
        resolve("fast", {"steady": {"se_target": -1.0}})
    with pytest.raises(InputError, match="'steady.se_inflation' must be >= 1"):
        resolve("fast", {"steady": {"se_inflation": 0.5}})


def test_config_file(tmp_path):
    p = tmp_path / "my.toml"
    p.write_text("[impeller]\nclearance = 0.02\n")
    assert resolve("smoke", p)["impeller"]["clearance"] == 0.02
    p.write_text("[impeller\n")
    with pytest.raises(InputError, match="not valid TOML"):
        resolve("smoke", p)


def test_run_shorter_than_the_transient_is_not_steady_but_has_a_mean():
    t, y = _series(lambda t: np.full_like(t, 50.0), t_end=0.3)
    ss = steady_state(t, y, RULE)
    assert not ss.steady and ss.mean == 50.0 and ss.n_batches == 0


def test_old_preset_name_report_is_r3mm():
    assert resolve("report") == resolve("r3mm")
    assert resolve("r3mm")["preset"] == "r3mm" and resolve("r3mm")["sand"]["radius"] == 0.003
