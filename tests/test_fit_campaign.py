"""The fit stage end to end: on the committed reconstructed raw/, on synth
campaigns with known lines, and through the ``sandcal fit`` command."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from sandcal import cli
from sandcal.fit import calibration_targets, fit_trendlines
from sandcal.fit import spec as S

ROOT = Path(__file__).resolve().parents[1]
RAW = ROOT / "raw"
TABLES_5_7 = ROOT / "labdata" / "tables5-7_rpm_300-500kPa.csv"


def _ingest(raw, dest):
    from sandcal.ingest import ingest_folder
    from sandcal.io.experiments import open_experiments

    ingest_folder(raw, dest, show_progress=False)
    return open_experiments(dest)


@pytest.fixture(scope="module")
def report_trend(tmp_path_factory):
    if not any(RAW.glob("*/session.toml")):
        pytest.skip("no committed raw/ campaign")
    ds = _ingest(RAW, tmp_path_factory.mktemp("raw") / "experiments.nc")
    return fit_trendlines(ds)


# --- acceptance on the committed reconstructed campaign ---------------------------


@pytest.mark.slow
def test_pooled_lines_reproduce_tables_5_to_7(report_trend):
    """Pooled (uncorrected) lines at 300/400/500 kPa within 10 rpm of the report's
    experimental rows (0 rpm = stalled)."""
    tab = pd.read_csv(TABLES_5_7, comment="#")
    assert len(tab) == 36
    tg = calibration_targets(report_trend, sorted(tab["pressure_kPa"].unique()))
    got = np.array(
        [
            float(
                tg["pooled_rpm_raw"].sel(
                    moisture=r.moisture_percent, mass=r.mass_kg, point=r.pressure_kPa
                )
            )
            for r in tab.itertuples()
        ]
    )
    diff = got - tab["rpm_exp"].to_numpy()
    assert np.all(np.isfinite(got))
    assert np.max(np.abs(diff)) <= 10.0, tab.assign(fit=got, diff=diff)
    # the report's stalls come out as stalls
    stalled = tab["rpm_exp"].to_numpy() == 0
    assert np.all(got[stalled] <= 10.0)


@pytest.mark.slow
def test_r2_above_the_report_threshold_except_the_broken_lines(report_trend):
    t = report_trend
    ok = t["line_status"] == S.OK
    low = (t["r2"] < 0.915) & ok
    allowed = xr.zeros_like(low)
    allowed.loc[{"moisture": 0.0, "mass": 10.0, "run": 2}] = True  # the different slope
    allowed.loc[{"moisture": 6.0}] = True  # the drying jump
    assert not bool((low & ~allowed).any()), t["r2"].where(low & ~allowed)
    assert int(ok.sum()) >= 40


@pytest.mark.slow
def test_the_reconstructions_deliberate_breaks_are_seen(report_trend):
    t = report_trend
    # 0 %, 10 kg: run 2 is not parallel to its own initial state, run 1 is; once the
    # day's initial state is taken out the two slopes differ by more than twice their standard error
    s1, s2 = (t.sel(moisture=0.0, mass=10.0, run=r) for r in (1, 2))
    z = abs(float(s1.slope_corrected - s2.slope_corrected)) / float(
        np.hypot(s1.slope_corrected_se, s2.slope_corrected_se)
    )
    assert z > 2
    assert abs(float(s1.slope_corrected - s2.slope_corrected)) > 0.08
    assert abs(float(s2.drop_slope)) > 3 * abs(float(s1.drop_slope))
    # 8 %: no gradient, so no line above mass 0 is fitted, none is invented
    st8 = t["line_status"].sel(moisture=8.0).where(t["mass"] > 0, S.NO_DATA)
    assert set(np.unique(st8.values)) <= {S.FREE_LINE, S.STALLED_LINE, S.NO_DATA}
    assert t["slope"].sel(moisture=8.0, mass=slice(0.1, None)).isnull().all()
    # 6 %: the dried sand jumps back to the initial state at high pressure
    reg6 = t["regime"].sel(moisture=6.0, mass=slice(7.0, None))
    jumped = ((reg6 == S.FREE) & (reg6.shift(pressure=1) == S.CONTACT)).any("pressure")
    assert bool(jumped.any())
    # the initial states differ between the runs, by up to ~160 rpm at 700 kPa
    assert 100 <= float(t["baseline_run_range_rpm"].sel(pressure=700).max()) <= 200


@pytest.mark.slow
def test_regimes_match_the_reconstructions_truth(report_trend):
    """Each step's regime against the one synth built the committed raw/ with."""
    from sandcal import synth
    from sandcal.io.labdata import read_labdata

    tr = synth.study_campaign(read_labdata(ROOT / "labdata")).truth
    t = report_trend
    tp = tr["true_pressure"].transpose("moisture", "mass", "pressure", "run")
    line = tr["intercept"] + tr["slope"] * tp
    base = tr["base_intercept"] + tr["base_slope"] * tp
    reg = tr["regime"]
    dried = (reg == synth.DRIED) & (line > tr["dry_threshold"])
    free = ((reg == synth.FREE) & (tr["mass"] > 0)) | dried
    rpm = xr.where(reg == synth.FREE, base, line)
    rpm = xr.where(dried, base, rpm)
    rpm = xr.where(reg == synth.STALL, 0.0, rpm)
    want = xr.where(
        rpm <= 0,
        S.STALLED,
        xr.where(tr["mass"] == 0, S.INITIAL, xr.where(free, S.FREE, S.CONTACT)),
    )
    got = t["regime"].transpose(*want.dims)
    has = got != S.NO_READING
    agree = int(((want == got) & has).sum()) / int(has.sum())
    assert int(has.sum()) > 1000
    assert agree >= 0.99, agree
    # every line synth made free rotation (mass > 0) is flagged so, none fitted
    whole_free = (reg == synth.FREE) & (tr["mass"] > 0)
    assert (t["line_status"].where(whole_free) == S.FREE_LINE).sum() == whole_free.sum()


@pytest.mark.slow
def test_synth_campaign_recovers_the_true_lines(tmp_path):
    """>= 95 % of fitted slopes and intercepts within 3 SE of the synth truth."""
    from sandcal import synth
    from sandcal.io.rawlogs import write_campaign

    design = synth.generic_design(
        [0.0, 2.0, 4.0], [0.0, 2.5, 3.75, 5.0, 6.25, 7.5, 8.75], free_mass=2.5
    )
    camp = synth.campaign(design, runs=(1, 2, 3, 4), seed=42, odd_lines={})
    write_campaign(tmp_path / "raw", camp.sessions, "reconstructed test campaign\n")
    t = fit_trendlines(_ingest(tmp_path / "raw", tmp_path / "experiments.nc"))
    truth = camp.truth
    ok = (t["line_status"] == S.OK) & (t["mass"] > 0)
    hits = []
    for prefix in ("", "odr_"):
        for p in ("slope", "intercept"):
            z = np.abs(t[prefix + p] - truth[p]) / t[prefix + p + "_se"]
            hits.append((z <= 3).values[ok.values])
    # and the initial states
    for p, tp in (("slope", "base_slope"), ("intercept", "base_intercept")):
        z = np.abs(t["baseline_" + p] - truth[tp]) / t["baseline_" + p + "_se"]
        hits.append((z <= 3).values.ravel())
    # and the calibration targets: corrected rpm at the points, errors propagated
    pts = xr.DataArray([300.0, 400.0, 500.0], dims="point", coords={"point": [300.0, 400.0, 500.0]})
    tg = calibration_targets(t, pts.values)
    base = truth["base_intercept"] + truth["base_slope"] * pts
    true_c = truth["intercept"] + truth["slope"] * pts - base + base.mean(["moisture", "run"])
    use = tg["valid"] & ~tg["stalled"] & (tg["mass"] > 0)
    z = (np.abs(tg["rpm"] - true_c) / tg["rpm_se"]).where(use)
    hits.append((z <= 3).values[use.transpose(*z.dims).values])
    assert int(use.sum()) >= 50
    hits = np.concatenate(hits)
    # the pooled step scatter finds synth's gauge error (normal, 8 kPa, cut at 25 kPa)
    assert 6.0 < float(t["pressure_sd_fit"].median()) < 10.0
    assert int(ok.sum()) >= 30
    assert hits.mean() >= 0.95, hits.mean()


# --- the command -------------------------------------------------------------


def _write_small(tmp_path):
    from _fit_data import make_experiments
    from sandcal.io.experiments import write_experiments

    ds, _ = make_experiments(seed=3)
    write_experiments(ds, tmp_path / "experiments.nc")
    return ds


def test_fit_command_writes_trendlines_and_the_table(tmp_path, capsys):
    from sandcal.io.trendlines import open_trendlines

    _write_small(tmp_path)
    rc = cli.main(
        [
            "fit",
            "--processed",
            str(tmp_path),
            "--at",
            "700",
            "--no-figures",
            "--r2-min",
            "0.99",
            "--summary",
            "2,10,1",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    t = open_trendlines(tmp_path / "trendlines.nc")
    assert t["slope"].dims == ("moisture", "mass", "run")
    assert t.attrs["r2_min"] == 0.99
    assert "source_sha256" in t.attrs and "sandcal_version" in t.attrs
    assert "rpm at 700 kPa" in out and "WLS on the step means" in out
    csv = pd.read_csv(tmp_path / "rpm_at_700kPa.csv", comment="#")
    row = csv[(csv.moisture_percent == 2) & (csv.mass_kg == 10)].iloc[0]
    want = float((t.intercept + t.slope * 700).sel(moisture=2.0, mass=10.0).mean())
    assert row.rpm == pytest.approx(want, abs=0.06)
    # an unchanged input gives the same lines again
    rc = cli.main(["fit", "--processed", str(tmp_path), "--no-figures", "--r2-min", "0.99"])
    xr.testing.assert_identical(open_trendlines(tmp_path / "trendlines.nc")["slope"], t["slope"])


def test_trendlines_round_trip(tmp_path):
    from _fit_data import make_experiments
    from sandcal.io.trendlines import open_trendlines, write_trendlines

    t = fit_trendlines(make_experiments(seed=4)[0])
    write_trendlines(t, tmp_path / "t.nc")
    back = open_trendlines(tmp_path / "t.nc")
    for name in (
        "slope",
        "intercept",
        "r2",
        "regime",
        "line_status",
        "baseline_ref_rpm",
        "rpm_corrected",
        "odr_slope",
    ):
        xr.testing.assert_allclose(back[name], t[name])
        assert back[name].attrs["long_name"] == t[name].attrs["long_name"]
    xr.testing.assert_allclose(
        calibration_targets(back, [400.0])["rpm"], calibration_targets(t, [400.0])["rpm"]
    )


@pytest.mark.parametrize("case", ["missing", "garbage", "foreign", "no_rpm"])
def test_bad_experiments_exit_2_without_traceback(tmp_path, capsys, case):
    path = tmp_path / "experiments.nc"
    if case == "garbage":
        path.write_text("moisture,mass\n1,2\n")
    elif case == "foreign":
        xr.Dataset({"temperature": ("time", np.arange(3.0))}).to_netcdf(path)
    elif case == "no_rpm":
        ds = _write_small(tmp_path)
        ds.drop_vars("rpm").to_netcdf(path)
    rc = cli.main(["fit", "--processed", str(tmp_path), "--no-figures"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "Traceback" not in err
    assert str(path) in err
    if case in ("foreign", "no_rpm"):
        assert "rpm" in err or "missing variable" in err
    assert not (tmp_path / "trendlines.nc").exists()


@pytest.mark.parametrize("case", ["missing", "garbage", "foreign"])
def test_bad_trendlines_files_are_input_errors(tmp_path, case):
    from sandcal.errors import InputError
    from sandcal.io.trendlines import open_trendlines

    path = tmp_path / "trendlines.nc"
    if case == "garbage":
        path.write_bytes(b"\x89HDF not really")
    elif case == "foreign":
        xr.Dataset({"slope": ("x", np.arange(3.0))}).to_netcdf(path)
    with pytest.raises(InputError) as exc:
        open_trendlines(path)
    assert str(path) in str(exc.value)


def test_bad_summary_argument_is_exit_2(tmp_path, capsys):
    _write_small(tmp_path)
    rc = cli.main(["fit", "--processed", str(tmp_path), "--no-figures", "--summary", "2,10"])
    assert rc == 2
    assert "MOISTURE,MASS,RUN" in capsys.readouterr().err


def test_the_old_report_option_still_prints_a_summary_and_says_it_is_deprecated(tmp_path, capsys):
    _write_small(tmp_path)
    rc = cli.main(["fit", "--processed", str(tmp_path), "--no-figures", "--report", "2,10,1"])
    out = capsys.readouterr()
    assert rc == 0
    assert "WLS on the step means" in out.out
    assert "--report is deprecated; use --summary" in out.err
    with pytest.raises(SystemExit):
        cli.main(["fit", "--help"])
    helptext = capsys.readouterr().out
    assert "--summary" in helptext and "--report" not in helptext
