"""``sandcal simulate``: where the drive and the CED come from, bad input, and one
smoke run by hand and one from a calibration (LAMMPS)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sandcal.cli import main
from sandcal.errors import InputError
from sandcal.single import conditions

ROOT = Path(__file__).resolve().parents[1]
BULK = ROOT / "labdata" / "bulk_density.csv"


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """A processed/ folder with a stand-in calibration.nc (points 300/400/500 kPa,
    moistures 0/2/4 %)."""
    from sandcal.calibrate import calibrate
    from sandcal.io.calibration import write_calibration
    from sandcal.standin import StandIn, make_targets

    processed = tmp_path_factory.mktemp("processed")
    sim = StandIn()
    write_calibration(calibrate(make_targets(sim, seed=2), sim), processed / "calibration.nc")
    return processed


def _cal(processed):
    from sandcal.io.calibration import open_calibration

    return open_calibration(processed / "calibration.nc")


def test_drive_and_ced_at_a_calibrated_point_are_its_own(calibration):
    ds = _cal(calibration)
    c = conditions(
        moisture=2.0,
        mass=10.0,
        pressure=400.0,
        calibration=calibration / "calibration.nc",
        bulk_density=BULK,
    )
    assert c.period == pytest.approx(float(ds.period.sel(point=400.0)))
    assert c.t_stall == pytest.approx(float(ds.t_stall.sel(point=400.0)))
    assert c.ced == pytest.approx(float(ds.ced.sel(moisture=2.0)))
    assert c.bulk_density == 1318.0
    assert c.sources["period"].startswith("calibrated at 400 kPa")
    assert c.sources["ced"].startswith("calibrated at 2 %")


def test_between_points_the_best_mapping_is_used(calibration):
    from sandcal.calibrate import MAPPINGS

    ds = _cal(calibration)
    best = json.loads(ds.attrs["best_mapping"])
    c = conditions(
        moisture=3.0,
        mass=10.0,
        pressure=350.0,
        calibration=calibration / "calibration.nc",
        bulk_density=BULK,
    )
    for name, x, got in (("period", 350.0, c.period), ("t_stall", 350.0, c.t_stall)):
        coef = ds[f"{name}_fit_coef"].sel({f"{name}_model": best[name]}).values
        _, f, k = MAPPINGS[best[name]]
        assert got == pytest.approx(f(x, *coef[:k]))
        assert c.sources[name].startswith(f"{best[name]} mapping at 350 kPa")
    # between the two neighbouring points
    lo, hi = sorted(float(ds.period.sel(point=p)) for p in (300.0, 400.0))
    assert lo < c.period < hi
    assert 0 < c.ced
    assert "mapping at 3 %" in c.sources["ced"]
    assert 1290.0 < c.bulk_density < 1318.0  # interpolated between 2 and 4 %
    far = conditions(
        moisture=2.0,
        mass=10.0,
        pressure=650.0,
        calibration=calibration / "calibration.nc",
        bulk_density=BULK,
    )
    assert "EXTRAPOLATED" in far.sources["period"]


def test_by_hand_needs_no_calibration(tmp_path):
    c = conditions(
        moisture=0.0,
        mass=5.0,
        ced=0.0,
        period=0.2,
        t_stall=3.0,
        calibration=tmp_path / "calibration.nc",
        bulk_density=BULK,
    )
    assert (c.period, c.t_stall, c.ced, c.bulk_density) == (0.2, 3.0, 0.0, 1550.0)
    assert c.pressure is None
    assert c.sources["period"] == "set by hand"
    # one missing and no calibration: a clear error
    with pytest.raises(InputError, match="--t-stall"):
        conditions(moisture=0.0, mass=5.0, ced=0.0, period=0.2, calibration=tmp_path / "x.nc")


def test_missing_value_without_calibration_is_exit_2(tmp_path, capsys):
    rc = main(
        [
            "simulate",
            "--moisture",
            "2",
            "--mass",
            "10",
            "--period",
            "0.2",
            "--processed",
            str(tmp_path),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2
    assert "no calibration" in err and "--t-stall" in err and "--ced" in err
    assert "sandcal calibrate" in err


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--mass", "ten"], "invalid float value"),
        (["--mass", "10", "--preset", "huge"], "invalid choice"),
        (["--mass", "10", "--bogus", "1"], "unrecognized arguments"),
    ],
)
def test_bad_option_is_exit_2(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--moisture", "0", *argv])
    assert exc.value.code == 2
    assert words in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--mass", "-1"], "--mass must be a number >= 0"),
        (["--mass", "5", "--t-stall", "0"], "--t-stall must be a positive number"),
        (["--mass", "5", "--dump-every", "-3"], "--dump-every must be >= 0"),
        (["--mass", "5", "--moisture", "30"], "no bulk density for 30 % moisture"),
    ],
)
def test_bad_value_is_exit_2(extra, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)  # labdata/bulk_density.csv
    argv = ["simulate", "--moisture", "0", "--period", "0.2", "--ced", "0"]
    argv += ["--t-stall", "3", "--processed", str(tmp_path), *extra]
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def _dump_header(path: Path) -> tuple[int, int, list[str]]:
    """(timestep, number of atoms, column names) of a LAMMPS text dump, checked
    the way OVITO's and ParaView's readers parse it."""
    lines = path.read_text().splitlines()
    assert lines[0] == "ITEM: TIMESTEP"
    step = int(lines[1])
    assert lines[2] == "ITEM: NUMBER OF ATOMS"
    n = int(lines[3])
    assert lines[4].startswith("ITEM: BOX BOUNDS")
    assert lines[8].startswith("ITEM: ATOMS ")
    cols = lines[8].split()[2:]
    rows = [ln.split() for ln in lines[9 : 9 + n]]
    assert len(rows) == n and all(len(r) == len(cols) for r in rows)
    return step, n, cols


def _decodes(path: Path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as im:
        im.load()
        assert im.format == "JPEG"
        return im.size


@pytest.mark.lammps
@pytest.mark.slow
def test_simulate_by_hand_writes_series_dump_and_snapshot(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "out"
    argv = ["simulate", "--moisture", "0", "--mass", "5", "--preset", "smoke"]
    argv += ["--period", "0.2", "--t-stall", "3", "--ced", "0"]
    argv += ["--processed", str(tmp_path / "processed"), "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr()
    text = capsys.readouterr().out
    m = re.search(r"rpm (\d+\.\d) ± (\d+\.\d)", text)
    assert m, text
    assert 0 < float(m.group(1)) < 2 * 60 / 0.2
    assert re.search(r"torques \[N m\]: sand \S+ ± \S+, motor \S+, friction \S+", text)
    ds = xr.open_dataset(out / "series.nc")
    assert {"time", "rpm", "sand_torque"} <= set(ds.variables)
    assert ds.attrs["steady_rpm"] == pytest.approx(float(m.group(1)), abs=0.06)
    sand = sorted((out / "dump").glob("sand.*.lammpstrj"), key=lambda p: int(p.name.split(".")[1]))
    imp = sorted((out / "dump").glob("impeller.*.lammpstrj"))
    assert len(sand) >= 2 and len(imp) == len(sand)
    step, n, cols = _dump_header(sand[-1])
    assert cols[:6] == ["id", "type", "radius", "x", "y", "z"]
    assert step > 0 and n > 100
    _, n_imp, _ = _dump_header(imp[0])
    assert n_imp > 10
    assert _decodes(out / "snapshot.jpg") == (960, 540)
    deck = (out / "run.in").read_text()
    assert "write_dump      all image snapshot.jpg" in deck
    assert np.isfinite(ds["rpm"].values).all()


@pytest.mark.lammps
@pytest.mark.slow
def test_simulate_takes_drive_and_ced_from_the_calibration(calibration, tmp_path, capsys):
    import shutil

    processed = tmp_path / "processed"
    shutil.copytree(calibration, processed)
    ds = _cal(processed)
    out = tmp_path / "out"
    argv = ["simulate", "--moisture", "2", "--mass", "4", "--pressure", "400"]
    argv += ["--preset", "smoke", "--processed", str(processed), "--out", str(out)]
    argv += ["--bulk-density", str(BULK), "--dump-every", "0"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "calibrated at 400 kPa" in text and "calibrated at 2 %" in text
    assert re.search(r"rpm \d+\.\d ± \d+\.\d", text)
    deck = (out / "run.in").read_text()

    def var(name):
        return float(re.search(rf"^variable\s+{name}\s+equal\s+(\S+)", deck, re.M).group(1))

    assert var("T_stall") == pytest.approx(float(ds.t_stall.sel(point=400.0)), rel=1e-9)
    assert var("w0") == pytest.approx(2 * np.pi / float(ds.period.sel(point=400.0)), rel=1e-9)
    assert var("CED") == pytest.approx(float(ds.ced.sel(moisture=2.0)), rel=1e-9)
    assert not (out / "dump").exists()
    _decodes(out / "snapshot.jpg")
