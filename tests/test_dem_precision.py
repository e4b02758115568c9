"""Precision on demand (``steady.se_target``): the steady-state rule in Python
on synthetic series, and the same rule inside LAMMPS (smoke preset)."""

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sandcal.dem.steady import SteadyRule, batch_means, steady_span, steady_state, window_stats

RULE = SteadyRule(t_discard=0.4, batch=0.05, window=4, k=2.0, rtol=0.0, atol=0.0)


def _series(f, t_end=3.0, dt=0.002, noise=0.0, seed=0):
    t = np.arange(1, int(round(t_end / dt)) + 1) * dt
    rng = np.random.default_rng(seed)
    return t, f(t) + noise * rng.standard_normal(t.size)


def _first_pass(b, rule):
    """The first j at which the last two windows of b[:j] agree (by hand)."""
    w = rule.window
    for j in range(2 * w, b.size + 1):
        w1, w0 = b[j - w : j], b[j - 2 * w : j - w]
        se = np.sqrt((w1.var() + w0.var()) / (w - 1))
        if abs(w1.mean() - w0.mean()) <= rule.k * se:
            return j
    return None


def test_without_a_target_the_rule_is_the_last_two_windows():
    # a series that settles from 150 to 200 rpm: the rule without a target
    # takes the last 2W batches, as it always did
    t, y = _series(lambda t: 200.0 - 50.0 * np.exp(-t / 0.2), noise=8.0, seed=3)
    b = batch_means(t, y, RULE.t_start, RULE.batch)
    ss = steady_state(t, y, RULE)
    assert ss.first_batch == b.size - 2 * RULE.window
    assert ss.mean == pytest.approx(b[-8:].mean())
    assert ss.se == pytest.approx(b[-8:].std(ddof=1) / np.sqrt(8))
    assert ss.precise


def test_with_a_target_the_sample_runs_from_the_first_steady_windows_to_the_end():
    t, y = _series(lambda t: 200.0 - 50.0 * np.exp(-t / 0.2), noise=8.0, seed=3)
    rule = SteadyRule(0.4, 0.05, 4, 2.0, 0.0, 0.0, se_target=0.5, se_inflation=1.4)
    b = batch_means(t, y, rule.t_start, rule.batch)
    j = _first_pass(b, rule)
    assert j is not None and j < b.size - 10  # the series goes on well past it
    first, ok, _, _ = steady_span(b, rule)
    assert ok and first == j - 8
    ss = steady_state(t, y, rule)
    sample = b[first:]
    assert ss.first_batch == first and ss.steady
    assert ss.mean == pytest.approx(sample.mean())
    assert ss.se == pytest.approx(sample.std(ddof=1) / np.sqrt(sample.size))
    # precise: se_inflation * se <= se_target, by the formula
    assert ss.precise == (1.4 * ss.se <= 1.01 * 0.5)
    loose = SteadyRule(0.4, 0.05, 4, 2.0, 0.0, 0.0, se_target=100.0, se_inflation=1.4)
    assert steady_state(t, y, loose).precise
    # another series (torque) is averaged over the same batches
    z = 2.0 * y
    mean, se = window_stats(t, z, rule, ss.first_batch)
    assert mean == pytest.approx(2.0 * ss.mean) and se == pytest.approx(2.0 * ss.se)


def test_with_a_target_a_drifting_series_is_not_steady():
    t, y = _series(lambda t: 100.0 + 40.0 * t, noise=2.0, seed=1)
    rule = SteadyRule(0.4, 0.05, 4, 2.0, 0.0, 0.0, se_target=1.0)
    ss = steady_state(t, y, rule)
    assert not ss.steady and not ss.precise  # a target is met only by a steady run
    assert ss.first_batch == batch_means(t, y, 0.4, 0.05).size - 8  # the last 2W, as before


@pytest.mark.lammps
@pytest.mark.slow
def test_lammps_stops_at_the_first_batch_that_is_precise_enough(tmp_path, beds):
    """Inside LAMMPS (precision.in) the run goes on after it is first steady and
    stops at the first batch at which the Python rule finds the target met."""
    from sandcal.dem import Simulator
    from sandcal.seam import SimParams

    p = SimParams(mass=5.0, ced=0.0, period=0.2, t_stall=3.0, seed=3)
    plain = Simulator("smoke", workdir=tmp_path / "plain", bed_cache=beds)(p)
    assert plain.ok and plain.steady and plain.extra["precise"]
    target = 0.6 * 1.4 * plain.rpm_se  # tighter than the plain run reached
    sim = Simulator(
        "smoke",
        config={"steady": {"se_target": target, "se_inflation": 1.4}},
        workdir=tmp_path / "precise",
        bed_cache=beds,
    )
    res = sim(p)
    assert res.ok and res.steady, res.reason
    assert res.extra["t_end"] > plain.extra["t_end"]  # it ran on
    assert res.extra["precise"] and res.extra["halted_early"]  # and stopped before t_max
    assert 1.4 * res.rpm_se <= 1.01 * target
    # the sample starts where the plain run stopped its window test
    assert res.extra["steady_from_s"] == pytest.approx(plain.extra["steady_from_s"])
    # Python's rule on the saved series: the batch before the last was not yet precise
    ds = xr.open_dataset(Path(res.workdir) / "series.nc")
    rule = SteadyRule(**json.loads(ds.attrs["steady_rule"]))
    t, y = ds["time"].values, ds["rpm"].values
    b = batch_means(t, y, rule.t_start, rule.batch)
    first = steady_span(b, rule)[0]
    before = b[first:-1]
    assert 1.4 * before.std(ddof=1) / np.sqrt(before.size) > 0.99 * target
    # the cache key and the identity see the target
    assert sim.identity()["config_hash"] != Simulator("smoke").identity()["config_hash"]


@pytest.mark.lammps
@pytest.mark.slow
def test_lammps_precision_in_each_stage_of_a_staged_run(tmp_path, beds):
    """Each stage of the lab's protocol has its own precision phase: the second
    stage starts, runs its window test and meets the target too."""
    from sandcal.dem import Simulator
    from sandcal.seam import SimParams

    cfg = {"steady": {"se_target": 8.0, "t_max": 2.0}}
    sim = Simulator("smoke", config=cfg, workdir=tmp_path, bed_cache=beds)
    drives = [(0.25, 2.5), (0.2, 3.0)]
    stages = [SimParams(mass=5.0, ced=0.0, period=a, t_stall=b, seed=3) for a, b in drives]
    results = sim.run_stages(stages)
    assert [r.status for r in results] == ["ok", "ok"]
    for r in results:
        assert r.steady and r.extra["precise"] and 1.4 * r.rpm_se <= 1.01 * 8.0
    assert [r.extra["stage"] for r in results] == [1, 2]


@pytest.mark.lammps
def test_lammps_tests_steadiness_first_where_the_python_rule_does(tmp_path, beds):
    """An empty drum is steady at the first possible test, t_check: LAMMPS
    stops there, not a batch later (t_check printed to 10 digits can round up
    past the step at which the 2W-th batch ends)."""
    from sandcal.dem import Simulator
    from sandcal.dem import config as cf
    from sandcal.seam import SimParams

    sim = Simulator("smoke", workdir=tmp_path, bed_cache=beds)
    p = SimParams(mass=0.0, ced=0.0, period=0.2, t_stall=3.0)
    res = sim(p)
    rule = sim.rule(p)
    dt, _ = cf.timestep(sim.cfg, 1.0)
    assert res.ok and res.steady
    assert res.extra["t_end"] == pytest.approx(rule.t_check, abs=1.5 * dt)
    assert steady_span(batch_means(*_series_of(res), rule.t_start, rule.batch), rule)[0] == 0


def _series_of(res):
    ds = xr.open_dataset(Path(res.workdir) / "series.nc")
    return ds["time"].values, ds["rpm"].values


def test_rigid_infile_holds_the_real_inertia_about_the_shaft():
    from sandcal.dem import config as cf
    from sandcal.dem import deck

    cfg = cf.resolve("fast")
    spheres = cf.impeller_spheres(cfg)
    rho = cf.impeller_density(spheres, cf.impeller_inertia(cfg))
    body = cf.impeller_body(spheres, rho)
    # about the shaft: the real parts' inertia, which sets the density
    assert body["izz"] == pytest.approx(cf.impeller_inertia(cfg), rel=1e-12)
    # the shaft is the spheres' intermediate principal axis (why a hold is needed)
    assert body["ixx"] < body["izz"] < body["iyy"]
    x, y, z, r = spheres.T
    m = rho * 4 / 3 * np.pi * r**3
    assert body["mass"] == pytest.approx(m.sum()) and body["zcm"] == pytest.approx(
        (m * z).sum() / m.sum()
    )
    row = deck.rigid_infile(body, lz=0.5).splitlines()[2].split()
    vals = [float(v) for v in row]
    assert vals[0] == 1 and len(vals) == 20  # ID, mass, xcm (3), I (6), vcm (3), L (3), image (3)
    assert vals[1:5] == pytest.approx([body["mass"], 0, 0, body["zcm"]])
    assert vals[5] == vals[6] == pytest.approx(body["iyy"])  # I_xx = I_yy >= I_zz
    assert vals[7] == pytest.approx(body["izz"]) and vals[8:14] == [0] * 6
    assert vals[16] == 0.5  # L_z


@pytest.mark.lammps
@pytest.mark.slow
def test_held_impeller_does_not_tilt_in_a_long_run(tmp_path, beds):
    """Left to turn for 4 s (the sphere assembly alone tilts after about 2.5 s
    and loses atoms at about 3.3 s with smoke), the held impeller keeps its
    shape and height, and its saved body state carries the spin."""
    from sandcal.dem import Simulator
    from sandcal.dem import config as cf
    from sandcal.seam import SimParams

    cfg = {"steady": {"t_max": 4.0, "se_target": 1e-6}, "numerics": {"hold_axis": True}}
    sim = Simulator("smoke", config=cfg, workdir=tmp_path, bed_cache=beds)
    res = sim(SimParams(mass=10.0, ced=0.0, period=0.2, t_stall=3.0, seed=3))
    assert res.ok, res.reason
    assert res.extra["t_end"] > 3.9
    folder = Path(res.workdir)
    row = (folder / "end.restart.rigid").read_text().split("\n")[3].split()
    vals = [float(v) for v in row]
    assert vals[2:4] == pytest.approx([0.0, 0.0], abs=1e-9)  # the centre of mass on the axis
    assert max(abs(v) for v in vals[8:11]) < 1e-12  # no products of inertia: no tilt
    # L_z = I w at the step the state was saved: the last thermo row, the run's
    # last step (rpm printed to 8 digits). Not the last 2 ms sample of the
    # series, an average that differed from the end by 16 % on a smoke bed
    log = (folder / "log.lammps").read_text().splitlines()
    end = log.index(next(ln for ln in reversed(log) if ln.startswith("Loop time of")))
    row = next(ln for ln in reversed(log[:end]) if ln.split() and ln.split()[0].isdigit())
    step, _, last_rpm = (float(v) for v in row.split()[:3])
    assert step == res.n_steps
    w = 2 * np.pi * last_rpm / 60
    assert vals[16] == pytest.approx(cf.impeller_inertia(sim.cfg) * w, rel=1e-6)  # L_z
