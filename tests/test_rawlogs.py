"""Parsers of the lab-log format: real-looking good files, each kind of bad file,
and hypothesis round trips of lab sheets, tachometer exports and session files."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sandcal.errors import InputError
from sandcal.io import rawlogs as rl

DATA = Path(__file__).parent / "data"
GOOD = DATA / "good" / "2020-01-12_mc2_run1"


# --------------------------------------------------------------------------
# good files
# --------------------------------------------------------------------------
def test_session_toml_good():
    meta = rl.parse_session_toml((GOOD / "session.toml").read_text())
    assert meta.moisture_content == 2.0
    assert meta.run == 1
    assert meta.date == dt.date(2020, 1, 12)
    assert meta.ambient_temperature == 38.0
    assert meta.pressure_resolution == 50.0
    assert meta.pressure_error == 25.0  # half the resolution
    assert meta.rpm_resolution == 0.1


def test_instruments_table_is_optional():
    meta = rl.parse_session_toml("[session]\nmoisture_content = 4\nrun = 2\ndate = 2020-01-13\n")
    assert (meta.pressure_resolution, meta.rpm_resolution) == (50.0, 0.1)
    assert meta.ambient_temperature is None


def test_regulator_good():
    text = (GOOD / "regulator.csv").read_text().splitlines()
    steps = rl.parse_regulator((GOOD / "regulator.csv").read_bytes())
    assert len(steps) == len(text) - 1
    row = text[3].split(",", 3)  # line 4 carries a quoted note with a comma
    assert steps.time[2] == np.datetime64(row[0])
    assert steps.mass[2] == float(row[1])
    assert steps.pressure[2] == float(row[2])
    assert steps.note[2] == "gauge needle shaking, read twice"
    assert np.all(np.diff(steps.time) > np.timedelta64(0))


def test_tachometer_good():
    lines = (GOOD / "tachometer.csv").read_text().splitlines()[1:]
    r = rl.parse_tachometer((GOOD / "tachometer.csv").read_bytes())
    assert len(r) == len(lines)
    for i, line in enumerate(lines):
        no, date, time, rpm = line.split(",")
        assert r.number[i] == int(no)
        assert r.time[i] == np.datetime64(f"{date.replace('/', '-')}T{time}")
        if rpm == "OL":
            assert np.isnan(r.rpm[i])
        else:
            assert r.rpm[i] == float(rpm)
    assert r.overload.sum() == sum(line.endswith(",OL") for line in lines) == 1
    assert (r.rpm == 0.0).sum() == sum(line.endswith(",0.0") for line in lines)


def test_crlf_and_trailing_blank_lines_are_read():
    data = (GOOD / "tachometer.csv").read_bytes()
    plain = rl.parse_tachometer(data)
    crlf = rl.parse_tachometer(data.replace(b"\n", b"\r\n") + b"\r\n\r\n")
    np.testing.assert_array_equal(plain.time, crlf.time)
    np.testing.assert_array_equal(plain.rpm, crlf.rpm)


def test_read_session_hashes_every_file():
    import hashlib

    lg = rl.read_session(GOOD)
    for name in rl.SESSION_FILES:
        assert lg.sha256[name] == hashlib.sha256((GOOD / name).read_bytes()).hexdigest()


# --------------------------------------------------------------------------
# bad files: the message names the file, the line and the value
# --------------------------------------------------------------------------
BAD_CASES = [
    # folder, file, line, value, words in the message
    ("unparsable_rpm", "tachometer.csv", 12, "17l.5", "RPM"),
    ("unparsable_time", "tachometer.csv", 20, "9:21:60", "Time"),
    ("malformed_tachometer_date", "tachometer.csv", 9, "2020/1/12", "Date"),
    ("unparsable_mass", "regulator.csv", 6, "7.5kg", "not a number"),
    ("regulator_time_backwards", "regulator.csv", 4, "2020-01-12T09:19:30", "not after"),
    ("tachometer_time_backwards", "tachometer.csv", 31, "2020-01-12 09:32:54", "backwards"),
    ("negative_mass", "regulator.csv", 7, "-7.50", "negative"),
    ("negative_pressure", "regulator.csv", 4, "-350", "negative"),
    ("missing_key", "session.toml", 1, None, "session.run"),
    ("malformed_date", "session.toml", 4, "date = 2020-13-12", "date"),
    ("date_not_a_date", "session.toml", 4, "12/01/2020", "date"),
]


@pytest.mark.parametrize("kind, fname, line, value, words", BAD_CASES)
def test_bad_file(kind, fname, line, value, words):
    folder = DATA / "bad" / kind / "2020-01-12_mc2_run1"
    with pytest.raises(InputError) as info:
        rl.read_session(folder)
    err = info.value
    assert Path(err.file) == folder / fname
    assert err.line == line
    assert err.value == value
    assert words in err.message
    text = str(err)
    assert text.startswith(f"{folder / fname}:{line}: ")
    if value is not None:
        assert text.endswith(f"({value!r})")


def test_wrong_header():
    with pytest.raises(InputError, match="header") as info:
        rl.parse_tachometer(b"No,Date,Time,rpm\n1,2020/01/12,09:00:00,1.0\n", file="t.csv")
    assert info.value.line == 1


def test_empty_line_inside_tachometer_export():
    data = b"No.,Date,Time,RPM\n1,2020/01/12,09:00:00,1.0\n\n2,2020/01/12,09:00:03,2.0\n"
    with pytest.raises(InputError, match="empty line") as info:
        rl.parse_tachometer(data, file="t.csv")
    assert info.value.line == 3


def test_negative_rpm_is_bad():
    data = b"No.,Date,Time,RPM\n1,2020/01/12,09:00:00,1.0\n2,2020/01/12,09:00:03,-2.0\n"
    with pytest.raises(InputError) as info:
        rl.parse_tachometer(data, file="t.csv")
    assert (info.value.line, info.value.value) == (3, "-2.0")


def test_time_with_zone_is_bad():
    data = b"time,added_mass_kg,pressure_kPa,note\n2020-01-12T09:00:00+01:00,0,0,\n"
    with pytest.raises(InputError, match="zone"):
        rl.parse_regulator(data, file="r.csv")


def test_run_must_be_positive_integer():
    with pytest.raises(InputError, match="run") as info:
        rl.parse_session_toml(
            "[session]\nmoisture_content = 2.0\nrun = 0\ndate = 2020-01-12\n", file="s.toml"
        )
    assert (info.value.line, info.value.value) == (3, 0)


def test_missing_file_in_session_folder(tmp_path):
    (tmp_path / "s1").mkdir()
    (tmp_path / "s1" / "session.toml").write_text((GOOD / "session.toml").read_text())
    with pytest.raises(InputError, match="lacks regulator.csv"):
        rl.find_sessions(tmp_path)


# --------------------------------------------------------------------------
# hypothesis round trips
# --------------------------------------------------------------------------
T0 = np.datetime64("2020-01-12T08:00:00", "s")

notes = st.text(
    alphabet=st.characters(codec="utf-8", exclude_categories=("Cs", "Cc", "Zl", "Zp")),
    max_size=30,
).filter(lambda s: s.strip() == s)


@st.composite
def lab_sheets(draw):
    n = draw(st.integers(1, 40))
    gaps = draw(st.lists(st.integers(1, 3600), min_size=n, max_size=n))
    masses = draw(st.lists(st.integers(0, 4000), min_size=n, max_size=n))  # 1/100 kg
    pressures = draw(st.lists(st.integers(0, 1000), min_size=n, max_size=n))
    note = draw(st.lists(notes, min_size=n, max_size=n))
    t = T0 + np.cumsum(gaps).astype("timedelta64[s]")
    return rl.Steps(
        time=t.astype("datetime64[ns]"),
        mass=np.array(masses) / 100.0,
        pressure=np.array(pressures, dtype=float),
        note=note,
    )


@settings(max_examples=60, deadline=None)
@given(lab_sheets())
def test_lab_sheet_round_trip(steps):
    back = rl.parse_regulator(rl.format_regulator(steps).encode())
    np.testing.assert_array_equal(back.time, steps.time)
    np.testing.assert_array_equal(back.mass, steps.mass)
    np.testing.assert_array_equal(back.pressure, steps.pressure)
    assert back.note == steps.note


@st.composite
def tachometer_exports(draw):
    n = draw(st.integers(0, 60))
    gaps = draw(st.lists(st.integers(0, 90_000), min_size=n, max_size=n))  # may cross midnight
    tenths = draw(st.lists(st.one_of(st.integers(0, 20_000), st.none()), min_size=n, max_size=n))
    t = T0 + np.cumsum(gaps, dtype=np.int64).astype("timedelta64[s]")
    rpm = np.array([np.nan if v is None else v / 10 for v in tenths], dtype=float)
    start = draw(st.integers(1, 10_000))
    return rl.Readings(time=t.astype("datetime64[ns]"), rpm=rpm, number=np.arange(start, start + n))


@settings(max_examples=60, deadline=None)
@given(tachometer_exports())
def test_tachometer_round_trip(readings):
    text = rl.format_tachometer(readings)
    back = rl.parse_tachometer(text.encode())
    np.testing.assert_array_equal(back.time, readings.time)
    np.testing.assert_array_equal(back.rpm, readings.rpm)  # NaN (OL) equal to NaN
    np.testing.assert_array_equal(back.number, readings.number)


@settings(max_examples=40, deadline=None)
@given(
    mc=st.floats(0, 100, allow_nan=False),
    run=st.integers(1, 99),
    date=st.dates(dt.date(1990, 1, 1), dt.date(2100, 1, 1)),
    temp=st.one_of(st.none(), st.floats(-40, 60, allow_nan=False)),
    text=notes,
    pres=st.floats(0.5, 500, allow_nan=False),
)
def test_session_toml_round_trip(mc, run, date, temp, text, pres):
    meta = rl.SessionMeta(mc, run, date, temp, text, text, text, pres, 0.1)
    assert rl.parse_session_toml(rl.format_session_toml(meta)) == meta


@pytest.mark.parametrize(
    "parse, data, line, words",
    [
        (
            rl.parse_tachometer,
            b"No.,Date,Time,RPM\n1,2020/01/12,09:00:00,1.0\n2,2020/01/12,09:00:03,2.0,5\n",
            3,
            "found 5",
        ),
        (
            rl.parse_tachometer,
            b"No.,Date,Time,RPM\n1,2020/01/12,09:00:00,1.0\n2,2020/01/12,09:00:03\n",
            3,
            "found 3",
        ),
        (
            rl.parse_tachometer,
            b"No.,Date,Time,RPM\n1,2020/01/12,09:00:00,1.0\n2,2020/01/12,09:00:03,\xff\n",
            3,
            "UTF-8",
        ),
        (
            rl.parse_regulator,
            b"time,added_mass_kg,pressure_kPa,note\n2020-01-12T09:00:00,0,0,a,b\n",
            2,
            "found 5",
        ),
    ],
)
def test_wrong_number_of_fields_or_bytes(parse, data, line, words):
    with pytest.raises(InputError, match=words) as info:
        parse(data, file="f.csv")
    assert info.value.line == line


# --------------------------------------------------------------------------
# revision 1.1: byte-order mark, rpm_max
# --------------------------------------------------------------------------
BOM = b"\xef\xbb\xbf"


def test_byte_order_mark_in_each_file():
    toml = (GOOD / "session.toml").read_bytes()
    assert rl.parse_session_toml((BOM + toml).decode()) == rl.parse_session_toml(toml.decode())
    for name, parse in (
        ("regulator.csv", rl.parse_regulator),
        ("tachometer.csv", rl.parse_tachometer),
    ):
        data = (GOOD / name).read_bytes()
        plain, bom = parse(data), parse(BOM + data.replace(b"\n", b"\r\n"))
        np.testing.assert_array_equal(plain.time, bom.time)
        assert len(plain) == len(bom)


def test_byte_order_mark_only_at_the_start():
    data = b"No.,Date,Time,RPM\n" + BOM + b"1,2020/01/12,09:00:00,1.0\n"
    with pytest.raises(InputError):
        rl.parse_tachometer(data, file="t.csv")


def test_bom_header_error_shows_no_bom():
    with pytest.raises(InputError, match="header") as info:
        rl.parse_tachometer(BOM + b"No,Date,Time,rpm\n", file="t.csv")
    assert info.value.value == "No,Date,Time,rpm"


def test_rpm_max():
    assert rl.parse_session_toml((GOOD / "session.toml").read_text()).rpm_max == 99999.0
    data = b"No.,Date,Time,RPM\n1,2020/01/12,09:00:00,OL\n2,2020/01/12,09:00:03,1e308\n"
    with pytest.raises(InputError, match="above the tachometer's range") as info:
        rl.parse_tachometer(data, file="t.csv")
    assert (info.value.line, info.value.value) == (3, "1e308")
    data = b"No.,Date,Time,RPM\r\n1,2020/01/12,09:00:00,250.0\r\n2,2020/01/12,09:00:03,250.1\r\n"
    assert rl.parse_tachometer(data, rpm_max=250.1).rpm.tolist() == [250.0, 250.1]
    with pytest.raises(InputError, match=r"rpm_max = 250 rpm") as info:
        rl.parse_tachometer(data, file="t.csv", rpm_max=250)
    assert (info.value.line, info.value.value) == (3, "250.1")


def test_rpm_max_round_trip():
    meta = rl.parse_session_toml((GOOD / "session.toml").read_text())
    assert "rpm_max" not in rl.format_session_toml(meta)  # the default is not written
    meta.rpm_max = 5000.0
    assert rl.parse_session_toml(rl.format_session_toml(meta)) == meta


def test_read_session_applies_rpm_max(tmp_path):
    import shutil

    folder = tmp_path / "s"
    shutil.copytree(GOOD, folder)
    toml = folder / "session.toml"
    toml.write_text(toml.read_text() + "rpm_max = 100\n")
    with pytest.raises(InputError, match="rpm_max = 100 rpm") as info:
        rl.read_session(folder)
    assert Path(info.value.file) == folder / "tachometer.csv"


def test_folder_name_is_free_text(tmp_path):
    """Any folder is a session (the name is free text), also one starting with
    '_'; only hidden folders ('.git', '.ipynb_checkpoints') are skipped."""
    import shutil

    shutil.copytree(GOOD, tmp_path / "_pilot run")
    (tmp_path / ".ipynb_checkpoints").mkdir()
    assert rl.find_sessions(tmp_path) == [tmp_path / "_pilot run"]
