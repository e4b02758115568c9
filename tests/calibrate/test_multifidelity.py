"""Multi-fidelity calibration: a fine simulator corrects a finished coarse search.

The coarse and the fine model are two analytic stand-ins whose sand torques
differ by a known factor, so the correction has a number to be checked against.
"""

import json
import math

import numpy as np
import pytest

from sandcal.calibrate import Settings
from sandcal.calibrate.calibration import search
from sandcal.calibrate.multifidelity import (
    TORQUE_FLOOR,
    Corrected,
    correction_points,
    log_ratio,
    multifidelity,
    ratios,
)
from sandcal.calibrate.runner import Record, make_params
from sandcal.calibrate.settings import omega
from sandcal.cli import main
from sandcal.seam import SimResult
from sandcal.standin import DEFAULT_TRUTH, StandIn, make_targets

COARSE = StandIn()
FACTOR = 0.6  # the fine model's sand torque is this times the coarse one's, at every speed
FINE = StandIn(k_static=COARSE.k_static * FACTOR, k_rate=COARSE.k_rate * FACTOR)


@pytest.fixture(scope="module")
def targets():
    return make_targets(FINE, seed=0)


@pytest.fixture(scope="module")
def coarse_state(targets):
    st, _wall = search(targets, COARSE)
    return st


@pytest.fixture(scope="module")
def result(coarse_state):
    return multifidelity(coarse_state, FINE, settings=Settings(max_runs=15))


def _record(params, rpm, sand_torque, tag):
    res = SimResult("ok", rpm=rpm, rpm_se=3.0, steady=True, sand_torque=sand_torque)
    return Record("k" + str(rpm), params, res, False, "test", {tag})


def test_free_run_ratio_is_the_log_of_fine_over_coarse_torque(coarse_state):
    S = coarse_state.S
    p = make_params(10.0, 3000.0, 0.2, 8.0, bulk_density=1300.0)
    rec = _record(p, 150.0, 1.7, (2.0, 10.0, 400.0))
    r, lower = log_ratio(rec, S, 2.0)
    assert not lower
    expected = math.log(1.7 / S.torque(2.0, 10.0, 3000.0, omega(150.0), 1300.0))
    assert r == pytest.approx(expected, rel=1e-12)
    C = Corrected(S, [rec])
    assert C.ratio == {(2.0, 10.0): pytest.approx(expected)}
    # the correction is the same factor at any speed, CED and bulk density
    w = omega(80.0)
    assert C.torque(2.0, 10.0, 500.0, w, 1250.0) == pytest.approx(
        S.torque(2.0, 10.0, 500.0, w, 1250.0) * math.exp(expected)
    )
    # a moisture and mass without a fine run keep the coarse torque
    assert C.torque(4.0, 10.0, 500.0, w) == S.torque(4.0, 10.0, 500.0, w)


def test_stalled_run_is_a_lower_bound_and_a_clear_paddle_is_floored(coarse_state):
    S = coarse_state.S
    tag = (0.0, 15.0, 400.0)
    stalled = _record(make_params(15.0, 0.0, 0.2, 8.0), 0.0, float("nan"), tag)
    r, lower = log_ratio(stalled, S, 0.0)
    assert lower
    assert r == pytest.approx(math.log(8.0 / S.torque0(0.0, 15.0, 0.0)))
    # a free run at a stronger drive that gives a smaller ratio does not lower it
    free = _record(make_params(15.0, 0.0, 0.15, 10.0), 60.0, 0.5, tag)
    r_free, _ = log_ratio(free, S, 0.0)
    assert r_free < r
    assert ratios([stalled, free], S)[(0.0, 15.0)] == pytest.approx(r)
    # two free runs: their mean
    free2 = _record(make_params(15.0, 0.0, 0.18, 9.0), 40.0, 0.9, tag)
    r2, _ = log_ratio(free2, S, 0.0)
    assert ratios([free, free2], S)[(0.0, 15.0)] == pytest.approx((r_free + r2) / 2)
    # a paddle that clears the bed (sand torque 0) counts as TORQUE_FLOOR
    clear = _record(make_params(15.0, 0.0, 0.15, 10.0), 300.0, 0.0, tag)
    r0, _ = log_ratio(clear, S, 0.0)
    assert r0 == pytest.approx(math.log(TORQUE_FLOOR / S.torque(0.0, 15.0, 0.0, omega(300.0), 0.0)))


def test_correction_points_are_one_per_moisture_and_mass_at_the_middle_point(coarse_state):
    keys = correction_points(coarse_state.problem)
    groups = {(t.moisture, t.mass) for t in coarse_state.problem.targets if t.mass > 0}
    assert sorted((k[0], k[1]) for k in keys) == sorted(groups)
    assert {k[2] for k in keys} == {400.0}


def test_coarse_alone_is_biased_and_the_correction_recovers_the_fine_truth(coarse_state, result):
    for p in result.point.values:
        true = DEFAULT_TRUTH.t_stall[float(p)]
        est = float(result.t_stall.sel(point=p))
        se = float(result.t_stall_se.sel(point=p))
        assert se > 0
        assert abs(est - true) < 3 * se, (p, est, true, se)
        # the coarse calibration of the same targets misses by far more
        assert abs(coarse_state.theta.t_stall[float(p)] - true) > 5 * se
        per, per_se = float(result.period.sel(point=p)), float(result.period_se.sel(point=p))
        assert abs(per - DEFAULT_TRUTH.period[float(p)]) < 3 * per_se
    for m in (2.0, 4.0):
        est, se = float(result.ced.sel(moisture=m)), float(result.ced_se.sel(moisture=m))
        assert abs(est - DEFAULT_TRUTH.ced[m]) < 3 * se, (m, est, se)


def test_fine_runs_within_budget_and_the_table_says_which_value_is_a_run(coarse_state, result):
    assert 0 < result.attrs["n_simulations_new"] <= 15
    assert result.attrs["coarse_n_simulations"] == len(coarse_state.runner.records)
    keys = result.model_sim_key.values
    fin = np.isfinite(result.difference.values)
    assert fin.sum() == 36  # every point has a model value
    run_keys = set(result.sim_key.values)
    for mo, m, p in correction_points(coarse_state.problem):
        assert keys[_at(result, mo, m, p)] in run_keys
    n_sur = int(np.sum(keys == "surrogate"))
    assert n_sur == result.attrs["n_model_from_surrogate"] == 36 - 9
    # each ratio is near log(FACTOR) corrected for the coarse surrogate's own error
    r = json.loads(result.attrs["fine_log_ratio"])
    assert len(r) == 9
    assert np.median(list(r.values())) == pytest.approx(math.log(FACTOR), abs=0.15)
    assert float(result.attrs["rms_difference"]) < 20.0
    # the noise is at least the coarse calibration's (the surrogate's shape is coarse)
    assert result.attrs["dem_noise_rpm"] >= coarse_state.sigma


def _at(ds, mo, m, p):
    return (
        int(np.where(ds.moisture.values == mo)[0][0]),
        int(np.where(ds.mass.values == m)[0][0]),
        int(np.where(ds.point.values == p)[0][0]),
    )


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--simulator", "standin", "--coarse-preset", "fast"], ("multi-fidelity", "DEM")),
        (["--preset", "r3mm", "--coarse-preset", "report"], ("must differ",)),
    ],
)
def test_coarse_preset_errors_are_exit_2(standin_cli, capsys, extra, words):
    processed, argv = standin_cli
    rc = main([*argv[:3], *extra])  # the simulator is part of *extra*
    err = capsys.readouterr().err
    assert rc == 2
    assert all(w in err for w in words) and "Traceback" not in err, err
    assert not (processed / "calibration.nc").exists()


def test_summary_says_which_model_values_are_runs(result):
    from sandcal.calibrate import summary

    text = summary(result)
    assert "multi-fidelity" in text
    assert f"{36 - 9} of 36 model values are the corrected surrogate's" in text
    # each ratio as a factor, e.g. "2 %/7.5 kg x0.61"
    r = json.loads(result.attrs["fine_log_ratio"])
    assert f"2 %/7.5 kg x{math.exp(r['2:7.5']):.2f}" in text


def test_csv_names_the_source_of_each_model_value(result, tmp_path):
    import pandas as pd

    from sandcal.io.calibration import write_model_vs_experiment

    csv = pd.read_csv(write_model_vs_experiment(result, tmp_path / "m.csv"), comment="#")
    assert (csv.model_source == "surrogate").sum() == 27
    runs = csv[csv.model_source == "run"]
    assert len(runs) == 9 and set(runs.point_kPa) == {400.0} and (runs.mass_kg > 0).all()


def test_benchmark_reads_a_finished_multifidelity_calibration(coarse_state, result, tmp_path):
    import importlib.util
    from pathlib import Path

    from sandcal.calibrate.result import assemble
    from sandcal.io.calibration import write_calibration

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location(
        "bench_mf", root / "benchmarks" / "bench_multifidelity.py"
    )
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    write_calibration(result, tmp_path / "calibration.nc")
    write_calibration(assemble(coarse_state, 1.0), tmp_path / "calibration_fast.nc")
    res = bench.run(tmp_path)
    assert res["fit_r3mm"][0] == pytest.approx(result.attrs["rms_difference"])
    assert res["fit_r3mm_runs_only"][2] == 9
    # one table row per point with a fine run: the 9 middle points
    assert len(res["pairs"]) == 9 and {r["point_kPa"] for r in res["pairs"]} == {400.0}
    for r in res["pairs"]:
        assert r["difference_rpm"] == pytest.approx(r["r3mm_rpm"] - r["fast_rpm"])
    # the first round, at the coarse answer: 9 runs, each beside its coarse twin
    first = res["first_round"]
    assert len(first) == 9
    assert sorted((r["moisture"], r["mass_kg"]) for r in first) == sorted(
        (k[0], k[1]) for k in correction_points(coarse_state.problem)
    )
    for r in first:
        # a coarse run is rarely at the final coarse answer itself: its drift says how far
        assert r["same_parameters"] or math.isfinite(r["fast_drift_rpm"])
        # the fine stand-in's bed resists less, so its paddle turns no slower
        assert r["r3mm_rpm"] >= r["fast_rpm"] - 3 * 3.0
    text = bench.show(res)
    assert "fit_r3mm_runs_only" in text and "r3mm (corrected)" in text


def test_check_runs_go_to_the_points_that_drifted_most(coarse_state):
    ds = multifidelity(coarse_state, FINE, settings=Settings(max_runs=11))
    assert ds.attrs["n_simulations_new"] == 11
    checks = [i for i, s in enumerate(ds.sim_stage.values) if str(s).startswith("fine check")]
    assert len(checks) == 2
    # the two checked points are those whose first run lay farthest (by the corrected
    # surrogate) from the final parameters, among the 9: the full run's drifts say which
    full = multifidelity(coarse_state, FINE, settings=Settings(max_runs=9))
    drift = {
        (float(m), float(k)): float(full.model_drift.sel(moisture=m, mass=k, point=400.0))
        for m in full.moisture.values
        for k in full.mass.values
        if k > 0 and np.isfinite(full.model_drift.sel(moisture=m, mass=k, point=400.0))
    }
    top = sorted(drift, key=lambda g: -drift[g])[:2]
    got = sorted(
        tuple(float(x) for x in str(ds.sim_targets.values[i]).split(":")[:2]) for i in checks
    )
    assert got == sorted(top)


def test_report_marks_the_surrogate_values(result):
    from sandcal.report.sections.calibration import calibration_sections

    mapping, mve, _runs = calibration_sections(result, [])
    assert "multi-fidelity" in mapping.render()
    html = mve.render()
    assert html.count(" (s)</td>") == 27
    assert "corrected surrogate" in html


def test_summary_names_the_groups_without_a_fine_run(coarse_state):
    from sandcal.calibrate import summary

    ds = multifidelity(coarse_state, FINE, settings=Settings(max_runs=4))
    text = summary(ds)
    assert "NOT CORRECTED" in text
    # the 5 groups beyond the budget of 4, by name
    line = next(x for x in text.splitlines() if x.startswith("NOT CORRECTED"))
    assert line.count(" kg") == 5
    full = summary(multifidelity(coarse_state, FINE, settings=Settings(max_runs=9)))
    assert "NOT CORRECTED" not in full
