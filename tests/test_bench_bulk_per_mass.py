"""bench_bulk_per_mass: which runs it reads, the torque balance that carries a
run to another drive, the crossing of a target and the mass law's fit (no
LAMMPS: run-cache entries written as a calibration writes them)."""

import io
import json
import math
import tarfile

import numpy as np
import pytest

from _bench import load_bench, unload

IDENT = {
    "simulator": "sandcal.dem",
    "preset": "fast",
    "config_hash": "f98f816d99806c5e",
    "lammps_version": "22 Jul 2025 - Update 4",
    "template_hash": "f146e1f87e666ed1",
    "code_hash": "f6433718b2a203bc",
}


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("bench_bulk_per_mass.py")
    yield mod
    unload(mod)


def entry(key, mass=10.0, bulk=1035.0, rpm=120.0, torque=1.5, status="ok", ident=None, **extra):
    params = {"mass": mass, "ced": 4.6, "period": 0.1904, "t_stall": 2.66, "seed": 1}
    params |= {"dt_scale": 1.0, "bulk_density": bulk} | extra
    return {
        "key": key,
        "format": 1,
        "created": "2026-12-22T00:45:01+00:00",
        "params": params,
        "identity": ident or IDENT,
        "result": {"status": status, "rpm": rpm, "rpm_se": 2.0, "sand_torque": torque},
    }


def write_tar(path, entries):
    with tarfile.open(path, "w:gz") as tf:
        for e in entries:
            data = json.dumps(e).encode()
            info = tarfile.TarInfo(f"runs/{e['key']}.json")
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))


def test_only_the_calibrations_model_its_contact_law_and_finished_runs_are_read(bench, tmp_path):
    other = IDENT | {"preset": "r3mm"}
    entries = [
        entry("a" * 64),
        entry("b" * 64, ident=other),  # another preset
        entry("c" * 64, ident=IDENT | {"code_hash": "0" * 16}),  # another model
        entry("d" * 64, sand=[["rolling_friction", 0.02]]),  # its own contact law
        entry("e" * 64, status="failed"),
    ]
    write_tar(tmp_path / "cache.tar.gz", entries)
    folder = tmp_path / "cache"
    (folder / "runs").mkdir(parents=True)
    (folder / "runs" / ("a" * 64 + ".json")).write_text(json.dumps(entries[0]))  # a duplicate
    (folder / "runs" / ("f" * 64 + ".json")).write_text(json.dumps(entry("f" * 64, mass=12.5)))
    runs = bench.load_runs([tmp_path / "cache.tar.gz"], [folder], IDENT)
    assert sorted(r["mass"] for r in runs) == [10.0, 12.5]
    assert all(r["rpm"] == 120.0 and r["sand_torque"] == 1.5 for r in runs)


def test_a_run_is_carried_to_the_answers_drive_by_the_torque_balance(bench):
    run = {"period": 0.19, "t_stall": 2.6, "rpm": 150.0, "sand_torque": 1.2}
    period, t_stall, c = 0.191, 2.7, 0.001
    w = bench.carried_rpm(run, period, t_stall, c) * 2 * math.pi / 60
    w0 = 2 * math.pi / period
    # T_stall (1 - w/w0) - c w = T_s at the new drive
    assert t_stall * (1 - w / w0) - c * w == pytest.approx(1.2, rel=1e-12)
    assert bench.carried_rpm(run, 0.19 * 1.05, 2.6, c) is None  # period 5 % away
    assert bench.carried_rpm(run, 0.19, 2.6 * 1.2, c) is None  # stall torque 20 % away
    stalled = run | {"rpm": 0.0}
    assert bench.carried_rpm(stalled, 0.19, 2.5, c) == 0.0  # a weaker motor stalls too
    assert bench.carried_rpm(stalled, 0.19, 2.7, c) is None  # a stronger one: not known


def test_the_crossing_is_interpolated_in_log_density_with_its_error(bench):
    levels = [(900.0, [100.0, 104.0]), (1000.0, [150.0]), (1100.0, [200.0, 196.0, 204.0])]
    r = bench.crossing(levels, target=175.0, target_se=3.0, noise=8.0)
    # between 1000 (150) and 1100 (200): half of the way in log rho
    assert r["rho"] == pytest.approx(math.sqrt(1000.0 * 1100.0))
    assert r["bracket"] == [1000.0, 1100.0] and r["bound"] == ""
    slope = 50.0 / math.log(1.1)
    var = 3.0**2 + (0.5**2 / 1 + 0.5**2 / 3) * 8.0**2
    assert r["rho_se"] == pytest.approx(r["rho"] * math.sqrt(var) / slope)
    assert bench.crossing(levels, 90.0, 3.0, 8.0)["bound"] == "below"
    assert bench.crossing(levels, 250.0, 3.0, 8.0) | {"rho": 1100.0} == bench.crossing(
        levels, 250.0, 3.0, 8.0
    )
    assert bench.crossing(levels, 250.0, 3.0, 8.0)["bound"] == "above"


def test_two_levels_that_noise_reversed_are_pooled(bench):
    # 0 %, 10 kg at 300 kPa: 1530 kg/m^3 ran faster than 1540
    levels = [(1035.0, [51.0]), (1530.0, [156.0]), (1540.0, [148.0])]
    rho, mean, n = bench.pooled_levels(levels)
    assert rho[0] == 1035.0 and mean[0] == 51.0
    assert rho[1] == pytest.approx(math.sqrt(1530.0 * 1540.0)) and mean[1] == 152.0
    assert list(n) == [1.0, 2.0]
    r = bench.crossing(levels, 149.6, 20.0, 8.2)
    assert r["bound"] == "" and 1035.0 < r["rho"] < 1540.0


def test_the_mass_law_is_recovered_from_its_own_crossings(bench):
    rho10, kappa = 1100.0, 0.3
    rows = []
    for m in (7.5, 10.0, 12.5):
        for k in range(3):
            rho = rho10 * (m / 10.0) ** kappa * math.exp(0.002 * (k - 1))
            rows.append({"mass": m, "rho": rho, "rho_se": 0.01 * rho, "bound": ""})
    rows.append({"mass": 15.0, "rho": 700.0, "bound": "below"})  # bounds are left out
    f = bench.power_law(rows)
    assert f["n"] == 9
    assert f["rho_10"] == pytest.approx(rho10, rel=1e-6)
    assert f["kappa"] == pytest.approx(kappa, abs=1e-6)
    assert 0 < f["kappa_se"] < 0.1
    x = np.log(np.array([r["mass"] for r in rows[:9]]) / 10.0)
    expected = 0.01 / math.sqrt(np.sum((x - x.mean()) ** 2))  # equal relative errors
    assert f["kappa_se"] == pytest.approx(expected, rel=1e-6)
    assert bench.power_law(rows[:3]) == {"n": 3}  # one mass: no fit
