"""``sandcal calibrate``: exit codes, outputs, dry run; calibration.nc round trip; figures."""

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from sandcal.cli import main
from sandcal.standin import StandIn, make_targets


@pytest.fixture
def fake_fit(monkeypatch, tmp_path):
    """A processed/ folder whose trendlines yield the stand-in's targets."""
    import sandcal.fit
    import sandcal.io.trendlines

    processed = tmp_path / "processed"
    processed.mkdir()
    (processed / "trendlines.nc").write_bytes(b"")  # opened through the patched reader
    targets = make_targets(StandIn(), seed=1)
    monkeypatch.setattr(sandcal.io.trendlines, "open_trendlines", lambda path: xr.Dataset())
    monkeypatch.setattr(sandcal.fit, "calibration_targets", lambda trend, points: targets)
    return processed


def test_missing_trendlines_is_exit_2_with_a_clear_message(tmp_path, capsys):
    rc = main(["calibrate", "--processed", str(tmp_path / "nowhere"), "--simulator", "standin"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "trendlines.nc" in err and "sandcal fit" in err
    assert "Traceback" not in err


def test_bad_points_is_exit_2(tmp_path, capsys):
    rc = main(["calibrate", "--processed", str(tmp_path), "--points", "300,abc"])
    assert rc == 2
    assert "--points" in capsys.readouterr().err


def test_point_not_in_targets_is_exit_2(fake_fit, capsys):
    rc = main(
        ["calibrate", "--processed", str(fake_fit), "--simulator", "standin", "--points", "300,450"]
    )
    assert rc == 2
    assert "450" in capsys.readouterr().err


@pytest.mark.slow
def test_calibrate_writes_outputs_and_reruns_from_cache(fake_fit, capsys):
    argv = ["calibrate", "--processed", str(fake_fit), "--simulator", "standin"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "DEM runs:" in out and "study period" in out and "RMS" in out
    ds = xr.open_dataset(fake_fit / "calibration.nc")
    assert ds.attrs["product"] == "sandcal calibration"
    n_new = ds.attrs["n_simulations_new"]
    # the search takes at most 40 runs; the two verification rounds (the default)
    # add at most one run per point with sand each, and a second bed (--verify-seeds 2)
    # at the points in contact
    stages = [str(s) for s in ds.sim_stage.values]
    n_verify = sum(s in ("verify final", "verify seeds") for s in stages)
    assert 0 < n_new - n_verify <= 40
    assert sum(s == "verify final" for s in stages) <= 2 * 27
    assert sum(s == "verify seeds" for s in stages) <= 2 * 27
    assert "verified: every point with sand was run at the reported parameters" in out
    assert len(list((fake_fit / "cache" / "runs").glob("*.json"))) == n_new
    csv = pd.read_csv(fake_fit / "model_vs_experiment.csv", comment="#")
    assert len(csv) == 36
    np.testing.assert_allclose(csv.difference_rpm, csv.model_rpm - csv.experiment_rpm, atol=1e-3)
    for name in ("calibration_period.png", "calibration_ced.png", "model_vs_experiment_4pct.png"):
        assert (fake_fit / "figures" / name).stat().st_size > 1000
    ds.close()
    assert main(argv + ["--no-figures"]) == 0
    assert "0 new" in capsys.readouterr().out


def test_dry_run_prints_the_plan_and_runs_nothing(fake_fit, capsys):
    assert (
        main(["calibrate", "--processed", str(fake_fit), "--simulator", "standin", "--dry-run"])
        == 0
    )
    out = capsys.readouterr().out
    assert "planned" in out and "estimated cost" in out
    assert not (fake_fit / "calibration.nc").exists()
    assert not (fake_fit / "cache" / "runs").exists()


def test_roundtrip_and_plots(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from sandcal.calibrate import calibrate
    from sandcal.io.calibration import (
        model_vs_experiment_table,
        open_calibration,
        write_calibration,
    )
    from sandcal.plot import calibration as pc

    sim = StandIn()
    ds = calibrate(make_targets(sim, seed=2), sim)
    path = write_calibration(ds, tmp_path / "calibration.nc")
    back = open_calibration(path)
    for name in ("period", "t_stall", "ced", "model_rpm", "sim_rpm", "period_fit_coef"):
        xr.testing.assert_allclose(back[name], ds[name])
    assert list(back.sim_status.values) == list(ds.sim_status.values)
    assert back.period.attrs["units"] == "s"
    tab = model_vs_experiment_table(back)
    assert len(tab) == 36
    ax = pc.plot_period(back)
    assert "[s]" in ax.get_ylabel()
    assert pc.plot_ced(back).get_xlabel().endswith("[percent]")
    ax = pc.plot_model_vs_experiment(back, 2.0)
    assert len(ax.lines) >= 3


def test_open_calibration_rejects_foreign_files(tmp_path):
    from sandcal.errors import InputError
    from sandcal.io.calibration import open_calibration

    with pytest.raises(InputError, match="no calibration file"):
        open_calibration(tmp_path / "missing.nc")
    xr.Dataset({"x": ("a", [1.0])}).to_netcdf(tmp_path / "other.nc")
    with pytest.raises(InputError, match="not a sandcal calibration"):
        open_calibration(tmp_path / "other.nc")


def test_interrupted_run_is_exit_130_and_the_next_call_runs_it(fake_fit, capsys, monkeypatch):
    """A run stopped from outside: exit 130 with what was stopped, nothing
    written but the runs that finished; the same command then completes."""
    import json

    import sandcal.standin
    from sandcal.seam import SimResult

    class Preempted(StandIn):
        def __call__(self, p):
            if p.mass == 10.0:
                return SimResult(
                    "interrupted", reason="run: LAMMPS stopped from outside by SIGTERM"
                )
            return super().__call__(p)

    argv = ["calibrate", "--processed", str(fake_fit), "--simulator", "standin", "--no-figures"]
    monkeypatch.setattr(sandcal.standin, "StandIn", Preempted)
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "interrupted (1 run(s) stopped from outside" in err and "SIGTERM" in err
    assert "run the same command again to resume" in err and "Traceback" not in err
    assert not (fake_fit / "calibration.nc").exists()
    n_cached = len(list((fake_fit / "cache" / "runs").glob("*.json")))
    monkeypatch.setattr(sandcal.standin, "StandIn", StandIn)
    assert main(argv) == 0
    ds = xr.open_dataset(fake_fit / "calibration.nc")
    assert json.loads(ds.attrs["failed_runs"]) == []
    assert ds.attrs["n_simulations_cached"] == n_cached
    ds.close()


def test_model_config_file_reaches_every_run(tmp_path):
    """``--model-config``: the file's DEM settings over the preset's, the
    calibration's own (a snapshot per run) on top, and a different cache key."""
    from sandcal import pipeline
    from sandcal.dem import config as cf

    f = tmp_path / "my_sand.toml"
    f.write_text(
        "[sand]\nfriction = 0.45\ncohesion_reach = 0.05\n[numerics]\nimage_final = false\n"
    )
    sim = pipeline.simulator("dem", tmp_path, preset="smoke", model_config_file=f)
    assert sim.cfg["sand"]["friction"] == 0.45
    assert sim.cfg["sand"]["cohesion_reach"] == 0.05
    assert sim.cfg["sand"]["radius"] == cf.resolve("smoke")["sand"]["radius"]  # the preset's
    assert sim.cfg["numerics"]["image_final"] is True  # the calibration's setting wins
    plain = pipeline.simulator("dem", tmp_path, preset="smoke")
    assert plain.cfg["sand"]["friction"] == cf.resolve("smoke")["sand"]["friction"]
    assert cf.config_hash(sim.cfg) != cf.config_hash(plain.cfg)
    # sandcal simulate takes the file as it is
    assert pipeline.model_config(f, "smoke", base={})["numerics"] == {"image_final": False}
    assert pipeline.model_config(None, "smoke", base={}) == {}


@pytest.mark.parametrize(
    "text, message",
    [
        ("[sand]\nfrictionn = 0.4\n", "unknown configuration key 'sand.frictionn'"),
        ("[sand\n", "not valid TOML"),
        ("[sand]\ncohesion_reach = -1.0\n", "'sand.cohesion_reach' must be in"),
        (None, "configuration file not found"),
    ],
)
def test_bad_model_config_is_exit_2_naming_the_file(fake_fit, tmp_path, capsys, text, message):
    f = tmp_path / "bad.toml"
    if text is not None:
        f.write_text(text)
    argv = ["calibrate", "--processed", str(fake_fit), "--model-config", str(f), "--dry-run"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "bad.toml" in err
    assert "Traceback" not in err


def test_model_config_with_the_stand_in_is_exit_2(fake_fit, tmp_path, capsys):
    f = tmp_path / "my.toml"
    f.write_text("[sand]\nfriction = 0.45\n")
    argv = ["calibrate", "--processed", str(fake_fit), "--simulator", "standin"]
    assert main([*argv, "--model-config", str(f), "--dry-run"]) == 2
    assert "needs --simulator dem" in capsys.readouterr().err


def test_precision_sets_the_runs_error_target(fake_fit, tmp_path, capsys):
    """``--precision F``: every DEM run of the calibration gets
    steady.se_target = F * sqrt(smallest lab error^2 + bed floor^2); a bad F,
    or the stand-in, is exit 2."""
    import math

    from sandcal import pipeline
    from sandcal.calibrate.settings import BED_SCATTER_RPM, run_se_target
    from sandcal.dem import config as cf

    sim, _kind, targets, _settings = pipeline._calibration_inputs(
        fake_fit, "dem", points=[300.0, 400.0], moistures=None, preset="smoke", precision=0.25
    )
    se = targets["pooled_rpm_se"].where(targets["mass"] > 0).values
    smallest = max(float(se[np.isfinite(se)].min()), 1.0)
    want = 0.25 * math.hypot(smallest, BED_SCATTER_RPM["smoke"])
    assert sim.cfg["steady"]["se_target"] == pytest.approx(want)
    assert run_se_target(0.25, targets, BED_SCATTER_RPM["smoke"]) == pytest.approx(want)
    assert sim.cfg["numerics"]["image_final"] is True  # the calibration's own setting stays
    plain = pipeline.simulator("dem", fake_fit, preset="smoke")
    assert plain.cfg["steady"]["se_target"] == cf.resolve("smoke")["steady"]["se_target"] == 0.0
    assert cf.config_hash(sim.cfg) != cf.config_hash(plain.cfg)  # a different cache key
    argv = ["calibrate", "--processed", str(fake_fit), "--dry-run"]
    assert main([*argv, "--precision", "1.5"]) == 2
    assert "--precision must be in [0, 1]" in capsys.readouterr().err
    assert main([*argv, "--simulator", "standin", "--precision", "0.25"]) == 2
    assert "--precision sets the DEM runs; it needs --simulator dem" in capsys.readouterr().err


def settings_spy(monkeypatch) -> list:
    """The list that receives the Settings of every calibration the CLI prepares."""
    import sandcal.pipeline

    seen = []
    inner = sandcal.pipeline._calibration_inputs

    def spy(*args, **kw):
        out = inner(*args, **kw)
        seen.append(out[3])
        return out

    monkeypatch.setattr(sandcal.pipeline, "_calibration_inputs", spy)
    return seen


def test_the_bed_mass_law_reaches_the_settings_from_the_table(fake_fit, monkeypatch, tmp_path):
    """``--bulk-density FILE`` with the column ``mass_exponent``: the calibration
    gets the bed's mass law (``Settings.bulk_mass_exponent``)."""
    table = tmp_path / "bulk.csv"
    table.write_text(
        "moisture_percent,bulk_density_kg_m3,mass_exponent\n0,1550,\n2,1108,0.31\n4,1290,\n"
    )
    seen = settings_spy(monkeypatch)
    argv = ["calibrate", "--processed", str(fake_fit), "--simulator", "standin", "--dry-run"]
    assert main([*argv, "--bulk-density", str(table)]) == 0
    (settings,) = seen
    assert settings.bulk_mass_exponent == {2.0: 0.31}
    assert settings.bed_density(2.0, 7.5, 1108.0) == pytest.approx(1108.0 * 0.75**0.31)
    assert settings.bulk_density == {0.0: 1550.0, 2.0: 1108.0, 4.0: 1290.0}


@pytest.mark.parametrize(
    "flag, dry, moist",
    [
        ([], True, True),
        (["--calibrate-dry-bulk-density"], True, True),  # the old flag: the default now
        (["--fixed-dry-bulk-density"], False, True),
        (["--fixed-bulk-density"], False, False),
    ],
)
def test_the_bulk_density_flags_reach_the_settings(fake_fit, monkeypatch, capsys, flag, dry, moist):
    """Every bulk density is calibrated by default (the dry one in stages 1+2);
    ``--fixed-dry-bulk-density`` fixes the dry one, ``--fixed-bulk-density``
    all of them, at the table's values."""
    seen = settings_spy(monkeypatch)
    argv = ["calibrate", "--processed", str(fake_fit), "--simulator", "standin", "--dry-run"]
    assert main(argv + flag) == 0
    (settings,) = seen
    assert settings.calibrate_dry_bulk is dry and settings.calibrate_bulk is moist
    assert settings.bulk_calibrated(0.0) is dry
    assert settings.bulk_calibrated(2.0) is moist
