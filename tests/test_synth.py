"""The reconstructed campaign: its lines reproduce the published tables, the
regimes and run offsets follow the report, it is deterministic, the committed
raw/ is exactly what `sandcal synth` writes, and synth -> ingest gives back
exactly the readings written."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sandcal import synth
from sandcal.cli import main
from sandcal.ingest import assign_readings
from sandcal.io.experiments import open_experiments
from sandcal.io.labdata import read_labdata
from sandcal.io.rawlogs import write_campaign

ROOT = Path(__file__).resolve().parents[1]
LABDATA = ROOT / "labdata"
RAW = ROOT / "raw"


@pytest.fixture(scope="module")
def tables():
    return read_labdata(LABDATA)


@pytest.fixture(scope="module")
def design(tables):
    return synth.study_design(tables)


@pytest.fixture(scope="module")
def report(tables):
    return synth.study_campaign(tables)


def _line(ds, w, m, p, run=None):
    sel = dict(moisture=w, mass=m) if run is None else dict(moisture=w, mass=m, run=run)
    return float(ds["intercept"].sel(sel) + ds["slope"].sel(sel) * p)


# --------------------------------------------------------------------------
# design against the tables
# --------------------------------------------------------------------------
def test_labdata_cites_tables():
    for f in LABDATA.glob("*.csv"):
        head = f.read_text().splitlines()[0]
        if f.name == "bulk_density.csv":  # the model input users replace: says it is not a table
            assert head.startswith("# Source: model input, NOT a table of the report"), f
            assert "IS 2386" in f.read_text()
        else:
            assert head.startswith("# Source: report"), f


def test_design_reproduces_tables_5_to_7(tables, design):
    for row in tables.rpm300_500.itertuples():
        v = _line(design, row.moisture_percent, row.mass_kg, row.pressure_kPa)
        if row.rpm_exp > 0:
            assert abs(v - row.rpm_exp) <= 4.0, row
        else:  # a stall: the line is at or below zero there
            assert v <= 1.0, row


def test_design_meets_table_4_where_tables_5_to_7_are_silent(tables, design):
    checked = 0
    for row in tables.rpm700.dropna().itertuples():
        for m in design["mass"].values:
            if not row.mass_from_kg <= m <= row.mass_to_kg:
                continue
            src = str(design["source"].sel(moisture=row.moisture_percent, mass=m).item())
            if src.startswith("table 4"):
                assert _line(design, row.moisture_percent, m, 700.0) == pytest.approx(row.rpm)
                checked += 1
    assert checked >= 8


def test_plan_of_table_3(tables, design):
    for row in tables.plan.itertuples():
        planned = design["regime"].sel(moisture=row.moisture_percent) != ""
        masses = design["mass"].values[planned.values]
        assert masses.min() == row.mass_min_kg and masses.max() == row.mass_max_kg
        # 15 pressures per mass; the printed point counts are one more than masses x 15
        assert masses.size * 15 == row.measuring_points - 1


def test_regimes_follow_the_report(design):
    reg = design["regime"]
    assert set(reg.sel(moisture=0.0, mass=[0, 2.5, 5, 7.5]).values) == {"free"}
    assert reg.sel(moisture=0.0, mass=10.0).item() == "sheared"
    for w in (2.0, 4.0, 6.0):
        assert reg.sel(moisture=w, mass=5.0).item() == "free"
        assert reg.sel(moisture=w, mass=7.5).item() != "free"
    assert set(reg.sel(moisture=6.0, mass=[7.5, 10, 11.25]).values) == {"dried"}
    assert set(reg.sel(moisture=8.0, mass=[7.5, 10.0]).values) == {"stall"}


# --------------------------------------------------------------------------
# the campaign's truth
# --------------------------------------------------------------------------
def test_run_initial_states_differ_linearly_up_to_160(report, design):
    t = report.truth
    for w in t["moisture"].values:
        b = t["base_intercept"].sel(moisture=w) + t["base_slope"].sel(moisture=w) * 700.0
        spread = float(abs(b.sel(run=1) - b.sel(run=2)))
        assert spread == pytest.approx(synth.RUN_SPREAD_700[w])
        a_diff = float(
            t["base_intercept"].sel(moisture=w, run=1) - t["base_intercept"].sel(moisture=w, run=2)
        )
        assert a_diff == 0.0  # the difference grows linearly from 0 kPa
        # the runs' mean is the design's initial-state line
        pooled = (
            design["base_intercept"].sel(moisture=w) + design["base_slope"].sel(moisture=w) * 700
        )
        assert float(b.mean()) == pytest.approx(float(pooled))
    assert max(synth.RUN_SPREAD_700.values()) == 160.0


def test_run_offset_carries_over_to_sand_lines(report):
    t = report.truth
    w, m = 2.0, 10.0
    d_sand = t["slope"].sel(moisture=w, mass=m, run=1) - t["slope"].sel(moisture=w, mass=m, run=2)
    d_base = t["base_slope"].sel(moisture=w, run=1) - t["base_slope"].sel(moisture=w, run=2)
    assert float(d_sand) == pytest.approx(float(d_base))


def test_odd_line_0pc_10kg_run_2(report):
    t = report.truth
    sel = dict(moisture=0.0, mass=10.0)

    def drop(run, p):
        base = (
            t["base_intercept"].sel(moisture=0.0, run=run)
            + t["base_slope"].sel(moisture=0.0, run=run) * p
        )
        line = t["intercept"].sel(**sel, run=run) + t["slope"].sel(**sel, run=run) * p
        return float(base - line)

    # run 1 parallel to its initial state, run 2 not
    assert drop(1, 300) == pytest.approx(drop(1, 700))
    assert abs(drop(2, 300) - drop(2, 700)) > 20
    assert sorted([drop(1, 300), drop(2, 300)]) == pytest.approx([42.0, 92.0], abs=3)


def test_true_pressure_within_half_a_mark(report):
    for s in report.sessions:
        err = s.true_pressure - s.steps.pressure
        assert np.all(np.abs(err) <= 25.0 + 1e-9)
        assert 3.0 < np.std(err[s.steps.pressure > 0]) < 12.0  # normal, sd 8 kPa


def test_reading_noise_about_the_true_line(report):
    """Turning readings scatter about the true rpm at the step's true pressure
    with the tachometer noise (sd 2 rpm) and sit on its 0.1 rpm grid."""
    t = report.truth
    resid = []
    for s in report.sessions:
        i = int(np.searchsorted(t["moisture"].values, s.meta.moisture_content))
        k = int(np.searchsorted(t["run"].values, s.meta.run))
        a = assign_readings(s.steps, s.readings)
        step = np.searchsorted(s.steps.time, a.time, side="right") - 1
        j = np.searchsorted(t["mass"].values, a.mass)
        true = synth.true_rpm(t, i, j, k, s.true_pressure[step])
        ok = (true > 20) & np.isfinite(a.rpm)
        resid.append(a.rpm[ok] - true[ok])
        tenths = a.rpm[np.isfinite(a.rpm)] * 10
        np.testing.assert_allclose(tenths, np.round(tenths), atol=1e-6)
    r = np.concatenate(resid)
    assert abs(r.mean()) < 0.2
    assert r.std() == pytest.approx(2.0, rel=0.1)


def test_stall_and_no_gradient_at_8pc(report):
    for s in report.sessions:
        if s.meta.moisture_content != 8.0:
            continue
        a = assign_readings(s.steps, s.readings)
        heavy = a.mass > 5.0
        assert np.all(a.rpm[heavy] == 0.0)
        assert np.nanmax(a.rpm[~heavy]) > 400  # free rotation otherwise


def test_6pc_sand_dries_back_to_initial_state(report):
    t = report.truth
    jumped = 0
    for s in report.sessions:
        if s.meta.moisture_content != 6.0:
            continue
        a = assign_readings(s.steps, s.readings)
        step = np.searchsorted(s.steps.time, a.time, side="right") - 1
        p = s.true_pressure[step]
        sel = dict(moisture=6.0, run=s.meta.run)
        line = (
            t["intercept"].sel(sel).values[np.searchsorted(t["mass"].values, a.mass)]
            + t["slope"].sel(sel).values[np.searchsorted(t["mass"].values, a.mass)] * p
        )
        base = float(t["base_intercept"].sel(sel)) + float(t["base_slope"].sel(sel)) * p
        thr = float(t["dry_threshold"].sel(sel))
        assert 200 <= thr <= 300
        dried = (a.mass > 5.0) & (line > thr) & np.isfinite(a.rpm)
        assert np.all(np.abs(a.rpm[dried] - base[dried]) < 10)
        jumped += dried.sum()
    assert jumped > 0


def test_pooled_trendlines_reproduce_tables_5_to_7(tables):
    """OLS per run through the step means of the committed raw/ (turning steps),
    averaged over the runs and clipped at 0, is within 10 rpm of Tables 5-7."""
    ds = open_experiments_from_raw()
    mean = ds["rpm"].mean("repeat")
    for row in tables.rpm300_500.itertuples():
        vals = []
        for run in ds["run"].values:
            y = mean.sel(moisture=row.moisture_percent, mass=row.mass_kg, run=run)
            ok = (y > 0).values
            if ok.sum() < 3:
                vals.append(0.0)
                continue
            b, a = np.polyfit(ds["pressure"].values[ok], y.values[ok], 1)
            vals.append(max(a + b * row.pressure_kPa, 0.0))
        assert abs(np.mean(vals) - row.rpm_exp) <= 10.0, (row, vals)


_RAW_DS = {}


def open_experiments_from_raw():
    if "ds" not in _RAW_DS:
        import tempfile

        from sandcal.ingest import ingest_folder

        with tempfile.TemporaryDirectory() as d:
            ingest_folder(RAW, Path(d) / "experiments.nc", show_progress=False)
            _RAW_DS["ds"] = open_experiments(Path(d) / "experiments.nc")
    return _RAW_DS["ds"]


# --------------------------------------------------------------------------
# determinism, the committed raw/, round trips
# --------------------------------------------------------------------------
def test_deterministic_for_a_seed(tables):
    a = synth.study_campaign(tables, seed=5)
    b = synth.study_campaign(tables, seed=5)
    c = synth.study_campaign(tables, seed=6)
    for x, y in zip(a.sessions, b.sessions, strict=True):
        np.testing.assert_array_equal(x.readings.rpm, y.readings.rpm)
        np.testing.assert_array_equal(x.readings.time, y.readings.time)
    xr.testing.assert_identical(a.truth, b.truth)
    assert not np.array_equal(
        a.sessions[0].readings.rpm, c.sessions[0].readings.rpm, equal_nan=True
    )


def _tree(folder):
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_committed_raw_is_what_synth_writes(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "raw"
    rc = main(["synth", str(out), "--truth", str(tmp_path / "truth.nc")])
    assert rc == 0
    assert "not measured" in capsys.readouterr().out
    assert _tree(out) == _tree(RAW)
    truth = xr.open_dataset(tmp_path / "truth.nc")
    assert {"intercept", "slope", "regime", "true_pressure"} <= set(truth.data_vars)
    truth.close()


def test_raw_readme_says_reconstructed():
    text = (RAW / "README.md").read_text()
    assert "RECONSTRUCTED" in text and "not measured" in text
    assert synth.REGENERATE in text
    for toml in RAW.glob("*/session.toml"):
        assert "not measured" in toml.read_text()


def test_committed_raw_ingests_cleanly_and_is_not_modified(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    before = _tree(RAW)
    rc = main(["ingest", "raw", "--processed", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "sessions: 10" in out
    assert _tree(RAW) == before
    ds = open_experiments(tmp_path / "experiments.nc")
    np.testing.assert_array_equal(ds["moisture"], [0, 2, 4, 6, 8])
    np.testing.assert_array_equal(ds["run"], [1, 2])
    assert ds["pressure"].values.tolist() == list(range(0, 701, 50))
    assert ds["session_date"].sel(moisture=2.0, run=1).values == np.datetime64("2020-01-12")
    assert float(ds["ambient_temperature"].sel(moisture=2.0, run=2)) == 24.0


def test_synth_refuses_to_replace_other_data(tmp_path, capsys):
    lab = tmp_path / "raw"
    lab.mkdir()
    (lab / "measured.csv").write_text("precious\n")
    rc = main(["synth", str(lab), "--labdata", str(LABDATA)])
    assert rc == 2
    assert "refusing" in capsys.readouterr().err
    assert (lab / "measured.csv").read_text() == "precious\n"


@pytest.mark.parametrize("seed", [0, 1])
def test_synth_ingest_round_trip_any_size(tmp_path, seed):
    """A campaign of another shape (3 moisture contents, 3 runs, 4 repeats, odd
    pressures) ingests to exactly the readings written."""
    design = synth.generic_design([1.0, 3.5, 9.0], [0.0, 1.25, 6.0, 8.5])
    camp = synth.campaign(
        design,
        runs=(1, 2, 3),
        pressures=[0, 75, 150, 325, 610],
        repeats=4,
        seed=seed,
        odd_repeat_rate=0.2,
        ol_rate=0.05,
    )
    write_campaign(tmp_path / "raw", camp.sessions, "RECONSTRUCTED test\n")
    from sandcal.ingest import ingest_folder

    s = ingest_folder(tmp_path / "raw", tmp_path / "experiments.nc", show_progress=False)
    assert s.readings == camp.n_readings
    ds = open_experiments(tmp_path / "experiments.nc")
    assert ds["rpm"].dims == ("moisture", "mass", "pressure", "run", "repeat")
    assert ds.sizes["run"] == 3
    kept = 0
    for sess in camp.sessions:
        a = assign_readings(sess.steps, sess.readings)
        got = ds["rpm"].sel(moisture=sess.meta.moisture_content, run=sess.meta.run)
        vals = got.values[
            np.searchsorted(ds["mass"].values, a.mass),
            np.searchsorted(ds["pressure"].values, a.pressure),
            a.repeat - 1,
        ]
        np.testing.assert_array_equal(vals, a.rpm)
        # and the readings written are the readings simulated
        first = sess.readings.time >= sess.steps.time[0]
        np.testing.assert_array_equal(
            np.sort(a.rpm[np.isfinite(a.rpm)]),
            np.sort(sess.readings.rpm[first][np.isfinite(sess.readings.rpm[first])]),
        )
        kept += a.rpm.size
    assert int(ds["reading_time"].notnull().sum()) == kept
