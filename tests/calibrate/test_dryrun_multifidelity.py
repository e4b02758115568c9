"""The dry run of a multi-fidelity calibration (``--preset r3mm --coarse-preset
fast --dry-run``): the coarse calibration's runs, then the fine ones, at the
coarse answer where a coarse calibration has finished, within the fine budget.

The coarse and the fine model are two analytic stand-ins (as in
``test_multifidelity.py``), so every planned run can be checked against the
calibration that would make it.
"""

from dataclasses import asdict, dataclass

import pytest

from sandcal.calibrate import Settings, plan, plan_table
from sandcal.calibrate.calibration import search
from sandcal.calibrate.dryrun import plan_multifidelity, theta_of
from sandcal.calibrate.multifidelity import correction_points
from sandcal.calibrate.result import assemble
from sandcal.calibrate.runner import RunCache, run_key
from sandcal.cli import main
from sandcal.standin import StandIn, make_targets

COARSE = StandIn()
FINE = StandIn(k_static=COARSE.k_static * 0.6, k_rate=COARSE.k_rate * 0.6)
BUDGET = 15


@pytest.fixture(scope="module")
def targets():
    return make_targets(FINE, seed=0)


@pytest.fixture(scope="module")
def finished(targets, tmp_path_factory):
    """A finished coarse calibration, its runs in a cache on disk."""
    cache = tmp_path_factory.mktemp("runs")
    st, wall = search(targets, COARSE, cache=cache)
    return assemble(st, wall, None), cache, st


def _split(rows):
    coarse = [r for r in rows if r["preset"] == "coarse"]
    fine = [r for r in rows if r["preset"] == "fine"]
    assert len(coarse) + len(fine) == len(rows)
    return coarse, fine


def test_without_a_coarse_calibration_the_coarse_plan_then_the_fine_budget(targets, tmp_path):
    rows = plan_multifidelity(
        targets,
        FINE,
        COARSE,
        cache=tmp_path / "runs",
        settings=Settings(max_runs=BUDGET),
        coarse_settings=Settings(),
    )
    coarse, fine = _split(rows)
    alone = plan(targets, COARSE, cache=tmp_path / "runs", settings=Settings())
    assert [r["phase"] for r in coarse] == [f"coarse: {r['phase']}" for r in alone]
    corr = [r for r in fine if r["phase"] == "fine: fine correction"]
    checks = [r for r in fine if r["phase"] == "fine: fine check"]
    keys = [(r["moisture"], r["mass"], r["point"]) for r in corr]
    assert keys == correction_points(_problem(targets))
    assert len(corr) == 9 and len(checks) == BUDGET - 9
    assert all(not r["exact"] and not r["cached"] for r in fine)
    assert all(r["fine_budget"] == BUDGET for r in fine)
    # the cost of each fine row is the fine simulator's estimate of it
    assert all(r["cost_s"] == FINE.estimate_cost(r["params"]) for r in fine)


def _problem(targets):
    from sandcal.calibrate.targets import select_targets

    return select_targets(targets, None, None, None, min_se=Settings().min_target_se)


def test_theta_of_a_calibration_is_its_answer(finished):
    ds, _cache, st = finished
    theta = theta_of(ds)
    assert theta.period == pytest.approx(st.theta.period)
    assert theta.t_stall == pytest.approx(st.theta.t_stall)
    assert theta.ced == pytest.approx(st.theta.ced)
    assert theta.bulk == pytest.approx(st.theta.bulk)


def test_a_finished_coarse_calibration_replays_free_and_sets_the_fine_runs(finished, targets):
    ds, cache, st = finished
    settings = Settings(max_runs=BUDGET)
    kw = dict(cache=cache, settings=settings, coarse_settings=Settings(), coarse_calibration=ds)
    rows = plan_multifidelity(targets, FINE, COARSE, **kw)
    coarse, fine = _split(rows)
    # every run of the coarse calibration, all in the cache: no cost
    assert len(coarse) == ds.sizes["sim"] == len(st.runner.records)
    assert all(r["cached"] and r["cost_s"] == 0.0 for r in coarse)
    assert {run_key(r["params"], COARSE.identity()) for r in coarse} == set(ds.sim_key.values)
    # the correction runs are exact: at the coarse answer, as the calibration makes them
    corr = [r for r in fine if r["phase"].endswith("correction")]
    assert len(corr) == 9 and all(r["exact"] and not r["cached"] for r in corr)
    for r in corr:
        key = (r["moisture"], r["mass"], r["point"])
        assert r["params"] == st.theta.params(*key, settings.seed, *settings.run_inputs(key[0]))
        assert r["params"].period == pytest.approx(float(ds.period.sel(point=key[2])), rel=1e-5)
    assert sum(r["phase"].endswith("check") for r in fine) == BUDGET - 9
    # one correction run done: it is cached, and the budget buys one more check
    first = corr[0]["params"]
    RunCache(cache).put(run_key(first, FINE.identity()), first, FINE.identity(), FINE(first))
    _c, fine2 = _split(plan_multifidelity(targets, FINE, COARSE, **kw))
    assert sum(r["cached"] for r in fine2) == 1
    assert sum(r["phase"].endswith("check") for r in fine2) == BUDGET - 8
    text = plan_table(rows, workers=2)
    n = len(coarse)
    assert f"coarse: {n} simulations ({n} cached), estimated 0 s" in text
    assert f"fine: {len(fine)} simulations (0 cached, at most {BUDGET} new (--fine-runs))" in text


def test_cli_dry_run_plans_the_fine_runs_at_the_finished_fast_answer(standin_cli, finished, capsys):
    """``sandcal calibrate --preset r3mm --coarse-preset fast --dry-run`` with a
    ``calibration_fast.nc`` in processed/: the r3mm runs at its drive; nothing runs."""
    from sandcal.io.calibration import write_calibration

    processed, argv = standin_cli
    ds, _cache, _st = finished
    write_calibration(ds, processed / "calibration_fast.nc")
    dem = [*argv[:3], "--simulator", "dem", "--preset", "r3mm", "--coarse-preset", "fast"]
    assert main([*dem, "--fine-runs", "10", "--dry-run"]) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("r3mm: fine correction")]
    assert len(lines) == 9
    period = f"{float(ds.period.sel(point=400.0)):9.4f}"
    assert all(period in ln for ln in lines)
    assert "at most 10 new (--fine-runs)" in out
    assert not (processed / "calibration.nc").exists()
    assert not (processed / "cache" / "runs").exists()
    # the stand-in has no presets: refused, as the calibration itself refuses it
    assert main([*argv, "--coarse-preset", "fast", "--dry-run"]) == 2
    assert "needs the DEM simulator" in capsys.readouterr().err


def test_a_budget_below_the_corrections_plans_only_what_it_runs(targets, finished, tmp_path):
    ds, cache, _st = finished
    kw = dict(coarse_settings=Settings(), coarse_calibration=ds)
    _c, fine = _split(
        plan_multifidelity(targets, FINE, COARSE, cache=cache, settings=Settings(max_runs=4), **kw)
    )
    # the first 4 corrections not in the cache (one may be, from the test above)
    assert sum(not r["cached"] for r in fine) == 4
    assert all(r["phase"].endswith("correction") for r in fine)
    _c, none = _split(
        plan_multifidelity(targets, FINE, COARSE, cache=cache, settings=Settings(max_runs=0), **kw)
    )
    # --fine-runs 0 runs no new fine run: only the cached ones are planned
    assert all(r["cached"] for r in none)
    assert len(none) == sum(r["cached"] for r in fine)


def test_negative_fine_runs_is_exit_2(standin_cli, capsys):
    _processed, argv = standin_cli
    assert main([*argv, "--fine-runs", "-1", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "--fine-runs must be at least 0" in err and "Traceback" not in err


@dataclass(frozen=True)
class _PresetStandIn(StandIn):
    """A stand-in that answers to a preset name, as the LAMMPS simulator does:
    ``r3mm`` is the fine model, any other the coarse one."""

    preset: str = "fast"


def _simulator(kind="dem", processed="processed", *, preset="fast", **_kw):
    base = FINE if preset == "r3mm" else COARSE
    return _PresetStandIn(**{**asdict(base), "preset": preset})


def test_after_a_multifidelity_calibration_the_dry_run_finds_every_run_cached(
    standin_cli, monkeypatch, capsys
):
    """``sandcal calibrate --preset r3mm --coarse-preset fast`` through the
    pipeline (its simulators stand-ins with preset names), then the same
    command with ``--dry-run``: the coarse calibration replays and every fine
    correction is found in the cache, so the plan costs nothing."""
    import sandcal.pipeline

    monkeypatch.setattr(sandcal.pipeline, "simulator", _simulator)
    processed, argv = standin_cli
    mf = [*argv[:3], "--simulator", "dem", "--preset", "r3mm", "--coarse-preset", "fast"]
    mf += ["--verify-rounds", "0", "--no-figures", "--labdata", str(processed / "none")]
    assert main(mf) == 0
    assert (processed / "calibration_fast.nc").exists() and (processed / "calibration.nc").exists()
    capsys.readouterr()
    assert main([*mf, "--dry-run"]) == 0
    out = capsys.readouterr().out
    corr = [ln for ln in out.splitlines() if ln.startswith("r3mm: fine correction")]
    assert len(corr) == 9 and all(ln.endswith("cached") for ln in corr)
    fast = [ln for ln in out.splitlines() if ln.startswith("fast: replay")]
    assert fast and all(ln.endswith("cached") for ln in fast)
    # the budget buys new runs only: a rerun may go on with that many more checks
    assert f"r3mm: {9 + BUDGET} simulations (9 cached, at most {BUDGET} new" in out
    checks = [ln for ln in out.splitlines() if ln.startswith("r3mm: fine check")]
    assert len(checks) == BUDGET and all(ln.endswith("estimate") for ln in checks)
    # they are planned at the coarse answer's drive (the corrections'), not the starting guess
    assert {ln.split()[7] for ln in checks} <= {ln.split()[7] for ln in corr}
