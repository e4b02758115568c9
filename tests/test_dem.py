"""The LAMMPS model against formulas (smoke preset; runs the ``lmp`` executable)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sandcal.dem import Simulator, deck, engine
from sandcal.dem import config as cf
from sandcal.seam import SimParams

pytestmark = pytest.mark.lammps


def smoke(tmp_path, beds, **config) -> Simulator:
    return Simulator("smoke", config=config or None, workdir=tmp_path, bed_cache=beds)


def test_no_sand_spin_up_follows_the_analytic_solution(tmp_path, beds):
    # I dw/dt = T_s (1 - w/w0) - c w  ->  w = w_inf (1 - exp(-t/tau)),
    # w_inf = T_s / (T_s/w0 + c), tau = I / (T_s/w0 + c)
    sim = smoke(
        tmp_path, beds, numerics={"sample_steps": 1}, steady={"t_max": 0.25, "t_discard": 0.05}
    )
    p = SimParams(mass=0.0, ced=0.0, period=0.2, t_stall=0.5)
    res = sim(p)
    assert res.ok, res.reason
    ds = xr.open_dataset(f"{res.workdir}/series.nc")
    w0 = 2 * math.pi / p.period
    a = p.t_stall / w0 + sim.cfg["drive"]["friction_coefficient"]
    w_inf, tau = p.t_stall / a, sim.inertia / a
    t = ds["time"].values
    w = ds["rpm"].values * 2 * math.pi / 60
    assert t[-1] > 4 * tau
    expect = w_inf * (1 - np.exp(-t / tau))
    assert np.max(np.abs(w - expect)) < 0.01 * w_inf
    at_tau = np.interp(tau, t, w)
    assert at_tau == pytest.approx(w_inf * (1 - math.exp(-1)), rel=0.01)
    # no sand: no sand torque, and motor - friction = I dw/dt = I w_inf/tau exp(-t/tau)
    assert np.all(ds["sand_torque"].values == 0.0)
    net = (ds["motor_torque"] - ds["friction_torque"]).values
    i = np.searchsorted(t, 2 * tau)
    assert net[i] == pytest.approx(sim.inertia * w_inf / tau * math.exp(-t[i] / tau), rel=0.01)


def _two_spheres(
    tmp_path, ced: float, gap: float, cohesive: bool | None = None, reach: float = 0.0
) -> float:
    """x force on sphere 2 of two sand spheres whose surfaces are *gap* apart (<0: overlap).

    ``cohesive=None``: the contact deck a run at *ced* gets (plain granular at
    CED = 0); True forces the SJKR2 table in. *reach*: ``sand.cohesion_reach``."""
    cfg = cf.resolve("smoke")
    r = cfg["sand"]["radius"]
    tmp_path.mkdir(parents=True, exist_ok=True)
    sim = Simulator("smoke", workdir=tmp_path, config={"sand": {"cohesion_reach": reach}})
    values = sim._common_values(ced, 1e-5)
    if cohesive is None:
        sim._write_contact(tmp_path, ced)
    else:
        (tmp_path / "contact.in").write_text(deck.contact_deck(r, cohesive, "multi"))
        # the table is for CED = 1: the deck's CED variable is the live one
        (tmp_path / "cohesion.table").write_text(deck.cohesion_table(1.0, r, r))
    text = f"""{deck.header(values)}
units si
atom_style sphere
atom_modify map array
boundary f f f
region box block -0.3 0.3 -0.3 0.3 -0.01 0.3 units box
create_box 2 box
create_atoms 1 single 0.0 0.0 0.1 units box
create_atoms 1 single {2 * r + gap:.12g} 0.0 0.1 units box
group sand type 1
set group sand diameter {2 * r}
set group sand density 2700
include contact.in
run 0
print "FX2 $(fx[2]:%.12e)"
"""
    (tmp_path / "two.in").write_text(text)
    done = engine.run_lammps("two.in", tmp_path, timeout_s=60)
    assert done.returncode == 0, "\n".join(done.tail)
    m = re.search(r"^FX2 (\S+)", (tmp_path / "log.lammps").read_text(), re.M)
    return float(m.group(1))


def test_two_spheres_hertz_and_sjkr2_cohesion(tmp_path):
    cfg = cf.resolve("smoke")
    r, e, nu = cfg["sand"]["radius"], cfg["sand"]["youngs_modulus"], cfg["sand"]["poisson_ratio"]
    delta, ced = 1e-4, 9000.0
    # Hertz: F = 4/3 E* sqrt(R* delta) delta, E* = E / 2(1 - nu^2), R* = r/2
    hertz = 4 / 3 * e / (2 * (1 - nu**2)) * math.sqrt(r / 2 * delta) * delta
    # SJKR2: F = CED' 2 pi (2 r r / 2r) delta, attractive, with the deck's
    # CED' = CED r / r_ref (the Bond number kept across sphere sizes)
    scale = r / cfg["sand"]["ced_reference_radius"]
    assert scale == pytest.approx(cf.cohesion_scale(cfg))
    coh = ced * scale * 2 * math.pi * r * delta
    f0 = _two_spheres(tmp_path / "a", 0.0, -delta)
    f1 = _two_spheres(tmp_path / "b", ced, -delta)
    assert f0 == pytest.approx(hertz, rel=1e-5)
    # pair table interpolates linearly in r^2: a few 1e-6 relative error
    assert f0 - f1 == pytest.approx(coh, rel=1e-5)
    # apart: no force at all
    assert _two_spheres(tmp_path / "c", ced, 1e-4) == 0.0
    # a dry deck is plain granular (no table): the same force to the last bit
    # as the table scaled by CED = 0
    dry = (tmp_path / "a" / "contact.in").read_text().splitlines()
    assert "pair_style      granular" in dry
    assert not any("table" in line for line in dry if not line.startswith("#"))
    assert not (tmp_path / "a" / "cohesion.table").exists()
    assert _two_spheres(tmp_path / "d", 0.0, -delta, cohesive=True) == f0


def test_cohesion_with_a_reach_acts_before_contact(tmp_path):
    """``sand.cohesion_reach``: the SJKR2 law with the overlap counted from a
    separation s_c = reach * R, so two spheres a gap g < s_c apart pull with
    CED' 2 pi R (s_c - g), in contact with CED' 2 pi R (s_c + delta) on top of
    Hertz, and not at all beyond s_c."""
    cfg = cf.resolve("smoke")
    r, reach, ced = cfg["sand"]["radius"], 0.05, 9000.0
    s_c = reach * r  # R = 2 r r / 2r = r for equal spheres
    coh = ced * cf.cohesion_scale(cfg) * 2 * math.pi * r
    gap = 0.4 * s_c
    assert _two_spheres(tmp_path / "a", ced, gap, reach=reach) == pytest.approx(
        -coh * (s_c - gap), rel=1e-5
    )
    assert _two_spheres(tmp_path / "b", ced, 1.2 * s_c, reach=reach) == 0.0
    delta = 1e-4
    hertz = _two_spheres(tmp_path / "c", 0.0, -delta, reach=reach)
    both = _two_spheres(tmp_path / "d", ced, -delta, reach=reach)
    assert hertz - both == pytest.approx(coh * (s_c + delta), rel=1e-5)
    # without a reach the same gap feels nothing (SJKR2)
    assert _two_spheres(tmp_path / "e", ced, gap) == 0.0


@pytest.mark.slow
def test_bed_mass_torque_balance_and_reuse(tmp_path, beds):
    sim = smoke(tmp_path, beds)
    p = SimParams(mass=10.0, ced=0.0, period=0.2, t_stall=3.0, seed=3)
    res = sim(p)
    assert res.ok, res.reason
    mp = cf.particle_mass(sim.cfg)
    # the bed holds round(m / m_p) spheres: the requested mass within one particle
    assert abs(res.extra["bed_mass"] - p.mass) <= mp
    bed = sim._bed_path(p).parent
    assert f"sand {res.extra['n_sand']} " in (bed / "bed.json").read_text()
    assert res.n_atoms == res.extra["n_sand"] + len(sim.spheres)
    # steady state: motor torque = sand torque + friction within the standard error
    ds = xr.open_dataset(f"{res.workdir}/series.nc")
    rule = sim.rule(p)
    from sandcal.dem.steady import window_stats

    resid = ds["motor_torque"] - ds["friction_torque"] - ds["sand_torque"]
    mean, se = window_stats(ds["time"].values, resid.values, rule)
    assert abs(mean) <= 2 * se + 1e-3
    assert res.motor_torque - res.friction_torque - res.sand_torque == pytest.approx(mean)
    assert res.sand_torque > 0.1  # the paddle is in the sand at 10 kg
    # the rule inside LAMMPS stopped the run where the rule in Python finds steady state
    assert res.steady and res.extra["halted_early"]
    assert res.extra["t_end"] < sim.cfg["steady"]["t_max"]
    # the same bed is reused, never filled twice (also by a retry at a smaller step)
    mtime = (bed / "bed.restart").stat().st_mtime_ns
    again = sim(SimParams(mass=10.0, ced=0.0, period=0.25, t_stall=3.0, seed=3, dt_scale=0.8))
    assert again.ok and (bed / "bed.restart").stat().st_mtime_ns == mtime
    assert again.extra["fill_wall_s"] == res.extra["fill_wall_s"]
    # the deck is saved next to the results
    assert "read_restart" in (Path(again.workdir) / "run.in").read_text()
    assert (Path(again.workdir) / "series.nc").exists()


@pytest.mark.slow
def test_rpm_falls_with_mass_and_with_cohesion(tmp_path, beds):
    sim = smoke(tmp_path, beds)

    def rpm(mass, ced):
        res = sim(SimParams(mass=mass, ced=ced, period=0.2, t_stall=3.0, seed=1))
        assert res.ok, res.reason
        return res

    light, heavy = rpm(5.0, 0.0), rpm(10.0, 0.0)
    assert light.rpm - heavy.rpm > 3 * math.hypot(light.rpm_se, heavy.rpm_se)
    wet = rpm(10.0, 50000.0)
    assert heavy.rpm - wet.rpm > 2 * math.hypot(heavy.rpm_se, wet.rpm_se)
    assert wet.sand_torque > heavy.sand_torque


def test_absurd_time_step_fails_with_a_reason(tmp_path, beds):
    sim = smoke(tmp_path, beds)
    res = sim(SimParams(mass=3.0, ced=0.0, period=0.2, t_stall=3.0, dt_scale=30.0))
    assert res.status == "failed"
    assert re.search(r"Lost atoms|NaN|energy not conserved|overlap by more than", res.reason), (
        res.reason
    )
    assert res.log_tail and np.isnan(res.rpm)


def test_timeout_is_interrupted_and_does_not_leave_a_bed(tmp_path):
    sim = Simulator("smoke", workdir=tmp_path, timeout_s=0.01)
    p = SimParams(mass=3.0, ced=0.0, period=0.2, t_stall=3.0)
    res = sim(p)  # the fill times out: stopped from outside, not a failure of the model
    assert res.status == "interrupted" and "timed out" in res.reason
    assert not sim._bed_path(p).exists()


def test_identity_and_cost(tmp_path):
    a = Simulator("smoke", workdir=tmp_path)
    b = Simulator("smoke", workdir=tmp_path, config={"impeller": {"clearance": 0.02}})
    ia, ib = a.identity(), b.identity()
    assert ia["preset"] == "smoke" and ia["lammps_version"].startswith("22 Jul 2025")
    assert ia["config_hash"] != ib["config_hash"] and ia["template_hash"] == ib["template_hash"]
    p = SimParams(mass=10.0, ced=0.0, period=0.2, t_stall=3.0)
    assert a.estimate_cost(p) > a.estimate_cost(SimParams(5.0, 0.0, 0.2, 3.0))


def test_unsettled_fill_fails_with_its_reason(tmp_path):
    cfg = {"fill": {"settle_min": 0.04, "settle_max": 0.08, "settle_speed": 1e-9}}
    sim = Simulator("smoke", config=cfg, workdir=tmp_path)
    p = SimParams(mass=2.0, ced=0.0, period=0.2, t_stall=1.0)
    res = sim(p)
    assert res.status == "failed"
    assert res.reason.startswith("fill: bed not settled after 0.08 s"), res.reason
    assert "SANDCAL_ERROR" in res.log_tail
    assert not sim._bed_path(p).exists()  # nothing half-done is cached


@pytest.mark.slow
def test_two_mpi_ranks_give_the_same_bed_and_a_steady_run(tmp_path, beds):
    p = SimParams(mass=4.0, ced=5000.0, period=0.2, t_stall=3.0)
    one = smoke(tmp_path / "one", beds)(p)
    sim2 = Simulator("smoke", workdir=tmp_path / "two", bed_cache=beds, mpi_ranks=2)
    two = sim2(p)
    assert one.ok and two.ok, (one.reason, two.reason)
    assert two.extra["n_sand"] == one.extra["n_sand"]
    assert two.rpm == pytest.approx(one.rpm, abs=4 * math.hypot(one.rpm_se, two.rpm_se) + 2)


def test_saved_deck_reruns_by_hand_to_the_same_series(tmp_path, beds):
    import shutil
    import subprocess

    from sandcal.io.lammps import read_ave_time

    res = smoke(tmp_path, beds)(SimParams(mass=3.0, ced=5000.0, period=0.2, t_stall=3.0))
    assert res.ok, res.reason
    run = Path(res.workdir)
    by_hand = tmp_path / "by_hand"
    by_hand.mkdir()
    deck_files = ("run.in", "stage.in", "precision.in", "impeller.rigid", "contact.in")
    for name in (*deck_files, "cohesion.table"):
        if (run / name).exists():  # impeller.rigid with numerics.hold_axis only
            shutil.copy(run / name, by_hand / name)
    subprocess.run(
        engine.command("run.in", 1),
        cwd=by_hand,
        env=engine.lammps_env(),
        check=True,
        capture_output=True,
        timeout=120,
    )
    names, ours = read_ave_time(run / "series.dat")
    _, theirs = read_ave_time(by_hand / "series.dat")
    assert names[:3] == ["TimeStep", "rpm", "T_motor"] and names[-1] == "stage"
    np.testing.assert_array_equal(ours, theirs)


def _rerun_by_hand(run: Path, folder: Path, contact: str, n_max: int | None = None) -> Path:
    """Run *run*'s deck again in *folder* with another ``contact.in``."""
    folder.mkdir()
    for name in ("stage.in", "precision.in", "impeller.rigid"):
        if (run / name).exists():  # impeller.rigid with numerics.hold_axis only
            (folder / name).write_text((run / name).read_text())
    text = (run / "run.in").read_text()
    if n_max is not None:
        text = re.sub(
            r"^variable\s+n_max\s+equal\s+\S+", f"variable n_max equal {n_max}", text, flags=re.M
        )
    (folder / "run.in").write_text(text)
    (folder / "contact.in").write_text(contact)
    r = cf.resolve("smoke")["sand"]["radius"]
    (folder / "cohesion.table").write_text(deck.cohesion_table(1.0, r, r))
    done = engine.run_lammps("run.in", folder, timeout_s=120)
    assert done.returncode == 0, "\n".join(done.tail)
    return folder


def _contact(cohesive: bool, neighbor: str) -> str:
    return deck.contact_deck(cf.resolve("smoke")["sand"]["radius"], cohesive, neighbor)


def test_dry_run_without_the_cohesion_table_is_the_same_run_to_the_bit(tmp_path, beds):
    from sandcal.io.lammps import read_ave_time

    # 10 kg of smoke spheres: the paddle digs in, so contacts and their history matter
    res = smoke(tmp_path, beds)(SimParams(mass=10.0, ced=0.0, period=0.2, t_stall=3.0))
    assert res.ok, res.reason
    run = Path(res.workdir)
    lines = (run / "contact.in").read_text().splitlines()
    assert "pair_style      granular" in lines
    hybrid = _rerun_by_hand(run, tmp_path / "hybrid", _contact(True, "multi"))
    names, ours = read_ave_time(run / "series.dat")
    _, theirs = read_ave_time(hybrid / "series.dat")
    assert len(ours) > 100 and np.ptp(ours[:, names.index("T_sand")]) > 0
    np.testing.assert_array_equal(ours, theirs)


def test_multi_and_bin_neighbour_lists_hold_the_same_pairs(tmp_path, beds):
    # the same bed, the same first step: the lists differ in order only
    res = smoke(tmp_path, beds)(SimParams(mass=10.0, ced=5000.0, period=0.2, t_stall=3.0))
    assert res.ok, res.reason
    run = Path(res.workdir)
    counts = {}
    for style in ("multi", "bin"):
        out = _rerun_by_hand(run, tmp_path / style, _contact(True, style), n_max=1)
        log = (out / "log.lammps").read_text()
        counts[style] = int(re.findall(r"^Total # of neighbors = (\d+)", log, re.M)[-1])
        info = re.findall(r"pair build: (\S+)", log)
        assert any(f"/{style}/" in b and b.endswith("/newtoff") for b in info), info
    assert counts["multi"] == counts["bin"] > 0


def test_with_stable_contacts_the_neighbour_style_does_not_change_the_run(tmp_path, beds):
    from sandcal.io.lammps import read_ave_time

    # a contact keeps its owner (newton off, no sorting), so no contact history
    # is ever handed over and the list style changes nothing, to the bit; with
    # newton on the rolling springs flip at each hand-over (docs/model.md)
    res = smoke(tmp_path, beds)(SimParams(mass=10.0, ced=5000.0, period=0.2, t_stall=3.0))
    assert res.ok, res.reason
    run = Path(res.workdir)
    head = (run / "run.in").read_text()
    assert "newton          off" in head and "sort 0 0.0" in head
    binned = _rerun_by_hand(run, tmp_path / "bin", _contact(True, "bin"))
    names, ours = read_ave_time(run / "series.dat")
    _, theirs = read_ave_time(binned / "series.dat")
    assert len(ours) > 100 and np.ptp(ours[:, names.index("T_sand")]) > 0
    np.testing.assert_array_equal(ours, theirs)


def _dump_frames(folder: Path) -> dict[int, np.ndarray]:
    """step -> rows (id, type, radius, x, y, z, ...) of the sand dumps, sorted by id."""
    frames = {}
    for f in (folder / "dump").glob("sand.*.lammpstrj"):
        a = np.loadtxt(f, skiprows=9, ndmin=2)
        frames[int(f.name.split(".")[1])] = a[np.argsort(a[:, 0])]
    return frames


@pytest.mark.slow
def test_frozen_deep_bed_stays_put_and_leaves_a_free_paddle_unchanged(tmp_path, beds):
    # 3 kg of 20 mm spheres: about one layer, below the paddle (30 mm), which turns
    # freely; freezing the sand below clearance - 15 mm = 15 mm (that layer) must not
    # change its speed at all, and the frozen spheres must not move
    common = {"steady": {"t_max": 0.3, "t_discard": 100.0}}
    full = smoke(tmp_path / "full", beds, numerics={"dump_every": 1000}, **common)
    frozen = smoke(
        tmp_path / "frozen", beds, numerics={"dump_every": 1000, "freeze_depth": 0.015}, **common
    )
    p = SimParams(mass=3.0, ced=0.0, period=0.2, t_stall=2.0)
    a, b = full(p), frozen(p)
    assert a.ok and b.ok, (a.reason, b.reason)
    z_freeze = frozen.freeze_level()
    assert z_freeze == pytest.approx(frozen.cfg["impeller"]["clearance"] - 0.015)
    run_in = (Path(b.workdir) / "run.in").read_text()
    assert "neigh_modify    exclude group frozen frozen" in run_in
    assert "fix             integrate mobile nve/sphere" in run_in
    # the paddle never touches this bed: the same speed to the last digit
    sa, sb = (xr.open_dataset(Path(r.workdir) / "series.nc") for r in (a, b))
    np.testing.assert_allclose(sb["rpm"].values, sa["rpm"].values, rtol=1e-9)
    # frozen spheres have not moved
    frames = _dump_frames(Path(b.workdir))
    first, last = frames[min(frames)], frames[max(frames)]
    deep = first[:, 5] < z_freeze
    assert deep.sum() > 100
    np.testing.assert_array_equal(last[deep, 3:6], first[deep, 3:6])
    assert np.all(last[deep, 6:9] == 0.0)
    # LAMMPS computes fewer pairs
    n_full = re.findall(
        r"^Total # of neighbors = (\d+)", (Path(a.workdir) / "log.lammps").read_text(), re.M
    )
    n_frz = re.findall(
        r"^Total # of neighbors = (\d+)", (Path(b.workdir) / "log.lammps").read_text(), re.M
    )
    assert int(n_frz[-1]) < int(n_full[-1])


def test_spheres_a_dense_insertion_cloud_cannot_take_go_into_a_second_one(tmp_path):
    """An insertion cloud at 0.9 volume fraction (above random close packing)
    cannot take every sphere: the rest go into a second cloud just above it, and
    the settled bed holds the requested number of spheres."""
    sim = Simulator("smoke", workdir=tmp_path, config={"fill": {"insert_fraction": 0.9}})
    path, meta = sim.ensure_bed(SimParams(15.0, 0.0, 0.2, 3.0, bulk_density=1550.0))
    n = cf.n_particles(15.0, sim.cfg, 1550.0)
    assert meta["n_sand"] == n and f"sand {n}" in meta["log"]
    log = (path.parent / "log.lammps").read_text()
    first = int(re.search(r"Only inserted (\d+) particles out of", log).group(1))
    assert 0 < first < n  # the first cloud really fell short
    assert f"Created {n - first} atoms" in log


def test_sorting_a_settled_bed_once_barely_disturbs_it(tmp_path, beds, monkeypatch):
    """``benchmarks/bench_sorted_bed.py`` settles a saved bed on for a while,
    as saved and sorted by position once. The sort hands some contacts over
    (their rolling springs reversed, ``deck.atoms_block``), which must leave a
    settled bed where it is: the mean sphere height agrees within 1 % of a
    sphere radius, while the sort really reordered the spheres (the two runs
    are not the same to the bit)."""
    from _bench import ROOT, load_bench, unload

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    mod = load_bench("bench_sorted_bed.py")
    try:
        sim = smoke(tmp_path, beds)
        path, _ = sim.ensure_bed(SimParams(10.0, 0.0, 0.2, 3.0, seed=5))
        a = mod.variant(path.parent, tmp_path / "a", False, 0.02)
        b = mod.variant(path.parent, tmp_path / "b", True, 0.02)
    finally:
        unload(mod)
    assert a["steps"] == b["steps"] > 10
    r = sim.cfg["sand"]["radius"]
    assert 0 < a["z_mean"] < 10 * r
    assert abs(b["z_mean"] - a["z_mean"]) < 0.01 * r
    assert abs(b["z_max"] - a["z_max"]) < 0.05 * r
    assert (a["vrms"], a["z_mean"], a["z_max"]) != (b["vrms"], b["z_mean"], b["z_max"])
