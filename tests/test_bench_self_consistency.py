"""The self-consistency benchmark's truth and its printed report (no LAMMPS)."""

from pathlib import Path

import pytest

from _bench import load_bench, unload

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("bench_self_consistency.py")
    yield mod
    unload(mod)


def test_truth_is_the_measured_fast_drive_and_the_labdata_bulk_densities(bench):
    from sandcal.io.labdata import read_bulk_density

    truth = bench.study_truth({2.0: 12000.0, 4.0: 21000.0})
    # the no-sand rows of the fast calibration 2a (benchmarks/calibrations)
    assert truth.period == pytest.approx({300.0: 0.264774, 400.0: 0.19005, 500.0: 0.148107})
    assert truth.t_stall == pytest.approx({300.0: 1.67892, 400.0: 2.32073, 500.0: 2.81277})
    assert truth.ced == {0.0: 0.0, 2.0: 12000.0, 4.0: 21000.0}
    bulk = read_bulk_density(ROOT / "labdata" / "bulk_density.csv")
    assert truth.bulk_density == {m: bulk[m] for m in (0.0, 2.0, 4.0)}
    looser = bench.study_truth({2.0: 12000.0, 4.0: 21000.0}, bulk_factor=0.88)
    assert looser.bulk_density == {0.0: bulk[0.0], 2.0: 0.88 * bulk[2.0], 4.0: 0.88 * bulk[4.0]}


def test_truth_takes_a_contact_law_per_moisture_from_the_calibrate_table(bench):
    # the table sandcal calibrate --sand-contact reads, given to the campaign
    from sandcal.io.labdata import read_sand_contact

    table = read_sand_contact(ROOT / "benchmarks" / "calibrations" / "sand_contact_2pct_pair.csv")
    truth = bench.study_truth({2.0: 12000.0, 4.0: 21000.0}, sand=table)
    assert truth.sand == {2.0: {"rolling_friction": 0.02, "wall_friction": 0.2}}
    assert truth.params(2.0, 10.0, 400.0, 7).sand == (
        ("rolling_friction", 0.02),
        ("wall_friction", 0.2),
    )
    assert truth.params(4.0, 10.0, 400.0, 7).sand == ()
    assert bench.study_truth({2.0: 12000.0, 4.0: 21000.0}).sand == {}


def test_report_names_every_parameter_the_worst_z_and_the_ced_errors(bench):
    keys = ("parameter", "coordinate", "units", "truth", "estimate", "se", "z", "fixed")
    values = [
        ("t_stall", 300.0, "N m", 2.0, 2.2, 0.1, 2.0, False),
        ("ced", 0.0, "J/m^3", 0.0, 0.0, 0.0, 0.0, True),
        ("ced", 2.0, "J/m^3", 12e3, 9e3, 2e3, -1.5, False),
    ]
    rows = [dict(zip(keys, v, strict=True)) for v in values]
    out = {
        "parameters": rows,
        "worst_abs_z": 2.0,
        "ced_relative_error": {"2": -0.25},
        "ced_relative_se": {"2": 2000 / 12000},
        "campaign_runs": 27,
        "calibration_runs": 40,
        "calibration_runs_used": 41,
        "campaign_wall_s": 100.0,
        "calibration_wall_s": 800.0,
        "preset": "fast",
        "workers": 2,
        "rms_difference": 12.0,
        "dem_noise_rpm": 8.1,
    }
    text = bench.report(out)
    assert "worst |z|: 2.00" in text and "fixed" in text
    assert "CED 2 %: relative error -25.0%, relative se 16.7%" in text
    assert "27 for the campaign, 40 new for the calibration (41 used)" in text


def test_json_has_no_nan(bench):
    out = bench._finite({"worst_abs_z": float("nan"), "parameters": [{"se": float("nan")}]})
    assert out == {"worst_abs_z": None, "parameters": [{"se": None}]}


def test_report_prints_the_dem_polish_of_each_moisture(bench):
    out = {
        "parameters": [],
        "worst_abs_z": float("nan"),
        "ced_relative_error": {},
        "ced_relative_se": {},
        "campaign_runs": 27,
        "calibration_runs": 60,
        "calibration_runs_used": 70,
        "campaign_wall_s": 1.0,
        "calibration_wall_s": 2.0,
        "preset": "smoke",
        "workers": 1,
        "rms_difference": 9.0,
        "dem_noise_rpm": 5.0,
        "dem_polish": {
            "2": {"from": 9000.0, "to": 13500.0, "chi2_before": 30.0, "chi2_after": 12.5,
                  "kept": True, "rounds": 2},
            "4": {"from": 21000.0, "to": 26000.0, "chi2_before": 8.0, "chi2_after": 9.1,
                  "kept": False},
        },
    }  # fmt: skip
    text = bench.report(out)
    assert "DEM polish 2 %: CED 9000 -> 13500 J/m^3, chi-square of its runs 30.0 -> 12.5, " \
        "kept (2 round(s))" in text  # fmt: skip
    assert "DEM polish 4 %: CED 21000 -> 26000 J/m^3" in text and "not kept (1 round(s))" in text


def test_dem_polish_without_a_verification_round_is_refused(bench, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(["--dem-polish", "--verify-rounds", "0", "--preset", "smoke"])
    assert exc.value.code == 2
    assert "--dem-polish needs --verify-rounds 1 or more" in capsys.readouterr().err
