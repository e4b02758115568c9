"""`sandcal ingest`: the experiments file from good sessions, exit code 2 and
the message for each kind of bad input, atomic replacement, provenance."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sandcal import schema as S
from sandcal.cli import main
from sandcal.errors import InputError
from sandcal.ingest import assign_readings, experiments_dataset
from sandcal.io import rawlogs as rl
from sandcal.io.experiments import open_experiments, write_experiments

DATA = Path(__file__).parent / "data"
GOOD = DATA / "good"


def _ingest(raw, out, capsys):
    rc = main(["ingest", str(raw), "--processed", str(out)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture
def good_nc(tmp_path, capsys):
    rc, out, err = _ingest(GOOD, tmp_path, capsys)
    assert rc == 0, err
    return tmp_path / "experiments.nc", out


def test_good_sessions_values(good_nc):
    path, _ = good_nc
    ds = xr.open_dataset(path)  # plain xarray opens it
    assert ds["rpm"].dims == S.EXPERIMENT_DIMS
    assert ds["rpm"].dtype == np.float64
    np.testing.assert_array_equal(ds["repeat"], np.arange(1, ds.sizes["repeat"] + 1))
    # every reading of the tachometer exports is in its cell, nothing else is
    n_values = 0
    for folder in sorted(GOOD.iterdir()):
        lg = rl.read_session(folder)
        a = assign_readings(lg.steps, lg.readings)
        sel = ds.sel(moisture=lg.meta.moisture_content, run=lg.meta.run)
        for m, p, r, v, t in zip(a.mass, a.pressure, a.repeat, a.rpm, a.time, strict=True):
            got = sel["rpm"].sel(mass=m, pressure=p, repeat=r).item()
            assert got == v or (np.isnan(got) and np.isnan(v))
            assert sel["reading_time"].sel(mass=m, pressure=p, repeat=r).values == t
        n_values += a.rpm.size
        assert sel["session_date"].values == np.datetime64(lg.meta.date, "ns")
        assert sel["ambient_temperature"].item() == lg.meta.ambient_temperature
        assert sel["pressure_error"].item() == lg.meta.pressure_resolution / 2
        assert sel["source_folder"].item() == folder.name
    assert int(ds["reading_time"].notnull().sum()) == n_values
    ds.close()


def test_ol_is_nan_and_zero_is_zero(good_nc):
    path, _ = good_nc
    ds = open_experiments(path)
    tach = (GOOD / "2020-01-12_mc2_run1" / "tachometer.csv").read_text().splitlines()[1:]
    n_zero_kept = sum(r.endswith(",0.0") for r in tach) - 2  # two zeros before the first step
    sel = ds["rpm"].sel(moisture=2.0, run=1)
    assert int((sel == 0).sum()) == n_zero_kept
    # the OL reading: a time but no rpm
    ol = ds["reading_time"].sel(moisture=2.0, run=1).notnull() & sel.isnull()
    assert int(ol.sum()) == 1


def test_units_and_long_names_everywhere(good_nc):
    ds = xr.open_dataset(good_nc[0])
    for name, var in ds.variables.items():
        assert "long_name" in var.attrs, name
        if name in ("reading_time", "session_date"):
            assert "since" in var.encoding["units"]
        elif name not in ("source_folder", "material", "operator"):
            assert var.attrs.get("units"), name
    assert ds["rpm"].attrs["units"] == "1/min"
    assert ds["pressure"].attrs["units"] == "kPa"
    assert ds["moisture"].attrs["units"] == "percent"
    ds.close()


def test_provenance(good_nc):
    ds = xr.open_dataset(good_nc[0])
    sha = json.loads(ds.attrs["source_sha256"])
    files = sorted(p for p in GOOD.rglob("*") if p.is_file())
    assert sorted(sha) == sorted(p.relative_to(GOOD).as_posix() for p in files)
    for p in files:
        assert sha[p.relative_to(GOOD).as_posix()] == hashlib.sha256(p.read_bytes()).hexdigest()
    assert ds.attrs["command"].startswith("sandcal ingest")
    assert ds.attrs["sandcal_version"]
    assert ds.attrs["created"][:2] == "20"
    ds.close()


def test_summary(good_nc):
    _, out = good_nc
    assert "sessions: 2" in out
    n = sum(len(p.read_text().splitlines()) - 1 for p in GOOD.rglob("tachometer.csv"))
    assert f"readings: {n} (1 OL" in out
    assert "readings left out: 2" in out
    assert "2020-01-12_mc2_run1: 2 before the first lab-sheet row" in out
    assert "steps with other than 5 readings: 0" in out


BAD = [
    ("unparsable_rpm", "tachometer.csv:12:", "'17l.5'"),
    ("unparsable_time", "tachometer.csv:20:", "'9:21:60'"),
    ("malformed_tachometer_date", "tachometer.csv:9:", "'2020/1/12'"),
    ("unparsable_mass", "regulator.csv:6:", "'7.5kg'"),
    ("regulator_time_backwards", "regulator.csv:4:", "'2020-01-12T09:19:30'"),
    ("tachometer_time_backwards", "tachometer.csv:31:", "'2020-01-12 09:32:54'"),
    ("negative_mass", "regulator.csv:7:", "'-7.50'"),
    ("negative_pressure", "regulator.csv:4:", "'-350'"),
    ("missing_key", "session.toml:1:", "session.run"),
    ("malformed_date", "session.toml:4:", "'date = 2020-13-12'"),
    ("date_not_a_date", "session.toml:4:", "'12/01/2020'"),
]


@pytest.mark.parametrize("kind, where, value", BAD)
def test_bad_input_exit_2_and_nothing_written(kind, where, value, tmp_path, capsys):
    rc, out, err = _ingest(DATA / "bad" / kind, tmp_path, capsys)
    assert rc == 2
    assert "Traceback" not in err
    assert f"2020-01-12_mc2_run1/{where} " in err
    assert value in err
    assert not (tmp_path / "experiments.nc").exists()
    assert not list(tmp_path.glob(".experiments.nc*"))  # no temporary left behind


def test_duplicate_session_names_both_folders(tmp_path, capsys):
    rc, _, err = _ingest(DATA / "bad" / "duplicate_session", tmp_path, capsys)
    assert rc == 2
    assert "2020-01-12_mc2_run1'" in err and "2020-01-12_mc2_run1_copy" in err
    assert "run 1" in err
    assert not (tmp_path / "experiments.nc").exists()


def test_failed_ingest_keeps_previous_file(good_nc, capsys):
    path, _ = good_nc
    before = path.read_bytes()
    for kind in ("unparsable_rpm", "negative_mass", "duplicate_session"):
        rc, _, _ = _ingest(DATA / "bad" / kind, path.parent, capsys)
        assert rc == 2
        assert path.read_bytes() == before


def test_raw_folder_is_not_modified(tmp_path, capsys):
    def state():
        return {
            p.relative_to(GOOD): (
                hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir",
                p.stat().st_mtime_ns,
            )
            for p in GOOD.rglob("*")
        }

    before = state()
    rc, _, _ = _ingest(GOOD, tmp_path, capsys)
    assert rc == 0
    assert state() == before


def test_not_a_folder(tmp_path, capsys):
    rc, _, err = _ingest(tmp_path / "nope", tmp_path, capsys)
    assert rc == 2 and "nope" in err


def _copy_good(tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(GOOD, raw)
    return raw


def test_same_step_set_twice_appends_repeats(tmp_path, capsys):
    """The operator re-set the gauge to an earlier (mass, pressure): the later
    readings become repeats 6.. of that cell, and the summary says so."""
    raw = _copy_good(tmp_path)
    reg = raw / "2020-01-13_mc2_run2" / "regulator.csv"
    lines = reg.read_text().splitlines()
    row = lines[3].split(",")  # line 4: 0 kg, 350 kPa -> re-set to 0 kg, 300 kPa
    row[2] = "300"
    lines[3] = ",".join(row)
    reg.write_text("\n".join(lines) + "\n")
    rc, out, _ = _ingest(raw, tmp_path / "out", capsys)
    assert rc == 0
    assert "set more than once in a session: 1" in out
    ds = open_experiments(tmp_path / "out" / "experiments.nc")
    cell = ds["rpm"].sel(moisture=2.0, run=2, mass=0.0, pressure=300.0)
    assert int(cell.notnull().sum()) == 10
    t = ds["reading_time"].sel(moisture=2.0, run=2, mass=0.0, pressure=300.0).values[:10]
    assert np.all(np.diff(t) > np.timedelta64(0))  # repeats numbered in time order
    assert ds.sizes["repeat"] == 10


def test_moisture_and_run_are_not_fixed(tmp_path, capsys):
    raw = _copy_good(tmp_path)
    toml = raw / "2020-01-13_mc2_run2" / "session.toml"
    toml.write_text(
        toml.read_text()
        .replace("moisture_content = 2.0", "moisture_content = 3.7")
        .replace("run = 2", "run = 7")
    )
    rc, _, _ = _ingest(raw, tmp_path / "out", capsys)
    assert rc == 0
    ds = open_experiments(tmp_path / "out" / "experiments.nc")
    np.testing.assert_array_equal(ds["moisture"], [2.0, 3.7])
    np.testing.assert_array_equal(ds["run"], [1, 7])
    assert ds["session_date"].sel(moisture=3.7, run=1).isnull()
    assert ds["source_folder"].sel(moisture=3.7, run=1).item() == ""


def test_streamed_file_equals_in_memory_dataset(good_nc, tmp_path):
    logs = [rl.read_session(f) for f in sorted(GOOD.iterdir())]
    mem = experiments_dataset(logs)
    write_experiments(mem, tmp_path / "mem.nc")
    a = open_experiments(good_nc[0])
    b = open_experiments(tmp_path / "mem.nc")
    for name in ("rpm", "reading_time", "pressure_error", "session_date", "ambient_temperature"):
        xr.testing.assert_identical(a[name].drop_attrs(), b[name].drop_attrs())


def test_open_experiments_errors(tmp_path):
    with pytest.raises(InputError, match="sandcal ingest"):
        open_experiments(tmp_path / "experiments.nc")
    (tmp_path / "text.nc").write_text("not netCDF")
    with pytest.raises(InputError, match="not a netCDF"):
        open_experiments(tmp_path / "text.nc")
    xr.Dataset({"x": ("a", [1.0])}).to_netcdf(tmp_path / "other.nc")
    with pytest.raises(InputError, match="missing variable 'rpm'"):
        open_experiments(tmp_path / "other.nc")


def test_interrupted_ingest_keeps_previous_file(good_nc, capsys, monkeypatch):
    """Ctrl-C half-way: exit 130, the previous experiments.nc is untouched and no
    temporary file is left; running the command again simply redoes it."""
    path, _ = good_nc
    before = path.read_bytes()
    calls = {"n": 0}
    real = rl.parse_tachometer

    def interrupted(data, file="tachometer.csv", **kw):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(data, file=file, **kw)

    monkeypatch.setattr(rl, "parse_tachometer", interrupted)
    rc, _, err = _ingest(GOOD, path.parent, capsys)
    assert rc == 130 and "interrupted" in err
    assert path.read_bytes() == before
    assert not list(path.parent.glob(".experiments.nc*"))
    monkeypatch.setattr(rl, "parse_tachometer", real)
    rc, _, _ = _ingest(GOOD, path.parent, capsys)
    assert rc == 0


# --------------------------------------------------------------------------
# lab log format 1.1: files as spreadsheets and instruments write them
# --------------------------------------------------------------------------
BOM = b"\xef\xbb\xbf"
RUN1 = "2020-01-12_mc2_run1"


def _set_reading(raw, line, value, session=RUN1):
    """Write *value* as the RPM of line *line* (1-based) of a tachometer export."""
    path = raw / session / "tachometer.csv"
    lines = path.read_text().splitlines()
    no, date, time, _ = lines[line - 1].split(",")
    lines[line - 1] = f"{no},{date},{time},{value}"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("crlf", [False, True])
@pytest.mark.parametrize("fname", rl.SESSION_FILES)
def test_byte_order_mark_is_accepted(fname, crlf, good_nc, tmp_path, capsys):
    """A file saved by a spreadsheet starts with a UTF-8 BOM (and may end its
    lines in CRLF): it ingests to the same values as the plain file."""
    raw = _copy_good(tmp_path)
    for session in (RUN1, "2020-01-13_mc2_run2"):
        path = raw / session / fname
        data = path.read_bytes()
        path.write_bytes(BOM + (data.replace(b"\n", b"\r\n") if crlf else data))
    rc, out, err = _ingest(raw, tmp_path / "out", capsys)
    assert rc == 0, err
    a = open_experiments(good_nc[0])
    b = open_experiments(tmp_path / "out" / "experiments.nc")
    for name in ("rpm", "reading_time", "pressure_error", "session_date", "ambient_temperature"):
        xr.testing.assert_identical(a[name], b[name])
    assert "without a single" not in out
    # the hash is of the file as it is on disk, BOM included
    sha = json.loads(b.attrs["source_sha256"])
    assert sha[f"{RUN1}/{fname}"] == hashlib.sha256((raw / RUN1 / fname).read_bytes()).hexdigest()


@pytest.mark.parametrize(
    "value, rpm_max, ok",
    [
        ("99999.0", None, True),  # at the default range: a reading
        ("100000.0", None, False),  # above it: an error
        ("1e308", None, False),
        ("500.0", 500, True),  # a custom range
        ("500.1", 500, False),
    ],
)
def test_reading_above_rpm_max(value, rpm_max, ok, tmp_path, capsys):
    raw = _copy_good(tmp_path)
    tach = _set_reading(raw, 12, value)
    if rpm_max is not None:
        toml = raw / RUN1 / "session.toml"
        toml.write_text(toml.read_text() + f"rpm_max = {rpm_max}\n")
    out_dir = tmp_path / "out"
    rc, _, err = _ingest(raw, out_dir, capsys)
    if ok:
        assert rc == 0, err
        ds = open_experiments(out_dir / "experiments.nc")
        assert float(value) in ds["rpm"].sel(moisture=2.0, run=1).values
        # the session's range is kept with the data
        assert float(ds["rpm_max"].sel(moisture=2.0, run=1)) == (rpm_max or 99999.0)
        assert ds["rpm_max"].attrs["units"] == ds["rpm"].attrs["units"]
        return
    assert rc == 2
    assert "Traceback" not in err
    assert f"{tach}:12: " in err
    assert f"rpm_max = {rpm_max or 99999} rpm" in err
    assert f"({value!r})" in err
    assert not out_dir.exists() or not list(out_dir.iterdir())  # nothing written


def test_bad_rpm_max_is_named(tmp_path, capsys):
    raw = _copy_good(tmp_path)
    toml = raw / RUN1 / "session.toml"
    toml.write_text(toml.read_text() + "rpm_max = -1\n")
    rc, _, err = _ingest(raw, tmp_path / "out", capsys)
    assert rc == 2
    assert f"{toml}:13: 'instruments.rpm_max' must be a positive number (-1)" in err


def test_session_without_a_reading_is_warned_about(tmp_path, capsys):
    """A tachometer export holding only its header ingests, and the summary
    names the session."""
    raw = _copy_good(tmp_path)
    tach = raw / "2020-01-13_mc2_run2" / "tachometer.csv"
    tach.write_bytes(BOM + b"No.,Date,Time,RPM\r\n")
    rc, out, err = _ingest(raw, tmp_path / "out", capsys)
    assert rc == 0, err
    assert "warning: 1 session(s) without a single valid reading:" in out
    assert "  2020-01-13_mc2_run2: tachometer.csv holds only its header" in out
    assert RUN1 + ":" not in out.split("warning:")[1].split("\n", 2)[1]
    ds = open_experiments(tmp_path / "out" / "experiments.nc")
    assert ds["rpm"].sel(moisture=2.0, run=2).isnull().all()
    assert ds["rpm"].sel(moisture=2.0, run=1).notnull().any()


def test_session_with_only_early_or_ol_readings_is_warned_about(tmp_path, capsys):
    raw = _copy_good(tmp_path)
    tach = raw / RUN1 / "tachometer.csv"
    lines = tach.read_text().splitlines()
    tach.write_text("\n".join(lines[:3]) + "\n")  # the two readings before the first step
    other = raw / "2020-01-13_mc2_run2" / "tachometer.csv"
    rows = other.read_text().splitlines()
    other.write_text("\n".join([rows[0]] + [r.rsplit(",", 1)[0] + ",OL" for r in rows[1:]]) + "\n")
    rc, out, err = _ingest(raw, tmp_path / "out", capsys)
    assert rc == 0, err
    assert "warning: 2 session(s) without a single valid reading:" in out
    assert f"  {RUN1}: all 2 readings are before the first lab-sheet row" in out
    assert f"  2020-01-13_mc2_run2: all {len(rows) - 1} readings are OL" in out
