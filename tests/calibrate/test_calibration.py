"""The three-stage calibration driven by the analytic stand-in."""

import json
import math

import numpy as np
import pytest

from sandcal.calibrate import STUDY_SELECTION, Settings, calibrate, period_for, plan, plan_table
from sandcal.calibrate.runner import RunCache, run_key
from sandcal.calibrate.targets import select_targets
from sandcal.seam import SimParams, SimResult
from sandcal.standin import DEFAULT_TRUTH, StandIn, make_targets

SIM = StandIn()


@pytest.fixture(scope="module")
def targets():
    return make_targets(SIM, seed=0)


@pytest.fixture(scope="module")
def result(targets):
    return calibrate(targets, SIM)


class Counting:
    """A simulator wrapper that counts calls and can fail or be interrupted."""

    def __init__(self, sim, interrupt_after=None, fail=None):
        self.sim, self.calls, self.interrupt_after, self.fail = sim, 0, interrupt_after, fail

    def identity(self):
        return self.sim.identity()

    def estimate_cost(self, p):
        return self.sim.estimate_cost(p)

    def __call__(self, p):
        if self.interrupt_after is not None and self.calls >= self.interrupt_after:
            raise KeyboardInterrupt
        self.calls += 1
        if self.fail is not None and self.fail(p):
            return SimResult("failed", reason="lost atoms")
        return self.sim(p)


def test_period_formula_inverts_the_no_sand_speed():
    c, t = 0.02, 8.0
    per = period_for(290.0, t, c)
    assert SIM.__class__(friction=c).steady_rpm(SimParams(0, 0, per, t)) == pytest.approx(290.0)


def test_recovers_the_true_parameters_within_their_uncertainty(result):
    for p in result.point.values:
        for name in ("period", "t_stall"):
            true = getattr(DEFAULT_TRUTH, name)[float(p)]
            est, se = float(result[name].sel(point=p)), float(result[f"{name}_se"].sel(point=p))
            assert se > 0
            assert abs(est - true) < 3 * se, (name, p, est, true, se)
    for m in (2.0, 4.0):
        est, se = float(result.ced.sel(moisture=m)), float(result.ced_se.sel(moisture=m))
        assert abs(est - DEFAULT_TRUTH.ced[m]) < 3 * se, (m, est, se)
    assert float(result.ced.sel(moisture=0.0)) == 0.0


def test_run_budget_and_selection(result):
    # 3 points x 3 moistures plus stage 2 within 40 simulations
    assert result.attrs["n_simulations_new"] <= 40
    assert result.sizes["sim"] == result.attrs["n_simulations_used"]
    # the report's 36 points
    assert result.attrs["n_points"] == 36
    for m, masses in STUDY_SELECTION.items():
        ok = np.isfinite(result.difference.sel(moisture=m)).any("point")
        assert sorted(result.mass.values[ok.values]) == list(masses)


def test_model_table_is_the_simulations_and_fits_the_targets(result, targets):
    diff = result.difference.values
    fin = np.isfinite(diff)
    assert result.attrs["rms_difference"] == pytest.approx(np.sqrt(np.mean(diff[fin] ** 2)))
    # the stand-in model is exact, so misfit is only measurement + DEM noise
    assert result.attrs["rms_difference"] < 10
    keys = set(result.sim_key.values)
    assert set(result.model_sim_key.values[fin]) <= keys
    # every model value is the steady rpm of the simulation it names
    i = list(result.sim_key.values).index(
        str(result.model_sim_key.sel(moisture=0.0, mass=10.0, point=400.0).values)
    )
    assert float(result.sim_rpm[i]) == float(
        result.model_rpm.sel(moisture=0.0, mass=10.0, point=400.0)
    )
    # drift between simulated and final parameters stays within the tolerance
    assert np.nanmax(result.model_drift.values) <= result.attrs["tolerance_rpm"] + 1e-9


def test_mappings_and_per_run_periods(result):
    assert set(result.period_model.values) == {"linear", "reciprocal", "exponential"}
    aic = result.period_fit_aic
    # three points: the 3-parameter exponential is not identified, the 2-parameter ones are
    assert np.isnan(aic.sel(period_model="exponential"))
    assert np.isfinite(aic.sel(period_model="linear"))
    lin = result.period_fit_coef.sel(period_model="linear")
    p = result.point.values
    chi2 = np.sum(
        (
            (lin.sel(coef="a").values + lin.sel(coef="b").values * p - result.period.values)
            / result.period_se.values
        )
        ** 2
    )
    assert float(aic.sel(period_model="linear")) == pytest.approx(chi2 + 4, rel=1e-6)
    assert result.period_run.dims == ("point", "run")
    assert np.all(np.isfinite(result.period_run.values))
    # each run's period comes from its own baseline: a faster baseline, a shorter period
    t = make_targets(SIM, seed=0)
    b = t.baseline_rpm.mean("moisture").sel(point=400.0).values
    pr = result.period_run.sel(point=400.0).values
    assert np.argsort(b).tolist() == np.argsort(-pr).tolist()


def test_session_periods_follow_formula_2(result, targets):
    # each session's period from its own baseline: period = 2 pi (1/w_b - c/T_stall)
    for m in (0.0, 4.0):
        for r in (1, 2):
            b = float(targets.baseline_rpm.sel(moisture=m, point=300.0, run=r))
            c = float(result.friction_coefficient.sel(point=300.0))
            t = float(result.t_stall.sel(point=300.0))
            expected = 2 * math.pi * (60 / (2 * math.pi * b) - c / t)
            got = float(result.period_session.sel(moisture=m, point=300.0, run=r))
            assert got == pytest.approx(expected, rel=1e-9)
    assert np.all(result.period_session_spread.values > 0)


def test_every_variable_has_units_and_long_name(result):
    for name, var in result.variables.items():
        if name in ("coef",) or name.endswith("_model"):
            continue
        assert "long_name" in var.attrs, name


@pytest.mark.slow
def test_rerun_hits_the_cache(tmp_path, targets):
    cache = tmp_path / "runs"
    first = calibrate(targets, SIM, cache=cache)
    n_files = len(list(cache.glob("*.json")))
    assert n_files == first.attrs["n_simulations_new"]
    sim = Counting(SIM)
    again = calibrate(targets, sim, cache=cache)
    assert sim.calls == 0
    assert again.attrs["n_simulations_new"] == 0
    np.testing.assert_allclose(again.t_stall.values, first.t_stall.values)
    np.testing.assert_allclose(again.ced.values, first.ced.values)


class Jittery(Counting):
    """Finishes runs in a scrambled order, as parallel LAMMPS runs do."""

    def __init__(self, sim):
        super().__init__(sim)
        self.rng = np.random.default_rng(7)

    def __call__(self, p):
        import time

        time.sleep(float(self.rng.uniform(0, 0.004)))
        return super().__call__(p)


@pytest.mark.slow
def test_rerun_after_parallel_run_repeats_nothing(tmp_path, targets):
    # the order in which parallel runs finish must not steer the solve, or a
    # rerun from the cache would ask for new simulations
    cache = tmp_path / "runs"
    first = calibrate(targets, Jittery(SIM), cache=cache, workers=4)
    sim = Counting(SIM)
    again = calibrate(targets, sim, cache=cache, workers=1)
    assert sim.calls == 0
    assert again.attrs["n_simulations_new"] == 0
    np.testing.assert_allclose(again.ced.values, first.ced.values)
    np.testing.assert_allclose(again.period.values, first.period.values)


@pytest.mark.slow
def test_kill_mid_run_then_resume_repeats_no_finished_run(tmp_path, targets):
    cache = tmp_path / "runs"
    killer = Counting(SIM, interrupt_after=7)
    with pytest.raises(KeyboardInterrupt):
        calibrate(targets, killer, cache=cache)
    assert len(list(cache.glob("*.json"))) == 7
    seen = {p.stem for p in cache.glob("*.json")}
    calls = []

    class Recorder(Counting):
        def __call__(self, p):
            calls.append(run_key(p, self.identity()))
            return super().__call__(p)

    res = calibrate(targets, Recorder(SIM), cache=cache)
    assert not seen & set(calls)
    ref = calibrate(targets, SIM)
    assert res.attrs["n_simulations_used"] == ref.attrs["n_simulations_used"]
    assert len(calls) + 7 == ref.attrs["n_simulations_new"]


def test_failed_run_is_retried_with_half_time_step_and_listed(targets):
    def bad(p):  # the 15 kg runs lose atoms at the full time step
        return p.mass == 15.0 and p.dt_scale == 1.0

    res = calibrate(targets, Counting(SIM, fail=bad))
    failed = json.loads(res.attrs["failed_runs"])
    assert failed and all(f["params"]["mass"] == 15.0 and f["retried"] for f in failed)
    status = dict(zip(res.sim_key.values, res.sim_status.values, strict=True))
    for f in failed:
        assert status[f["key"]] == "failed"
    retries = res.sim_dt_scale.values == 0.5
    assert retries.sum() == len(failed)
    assert set(res.sim_retry_of.values[retries]) == {f["key"] for f in failed}
    # the retried 15 kg points still enter the table
    assert np.isfinite(res.model_rpm.sel(moisture=0.0, mass=15.0)).all()


def test_run_that_always_fails_never_aborts(targets):
    res = calibrate(targets, Counting(SIM, fail=lambda p: p.mass == 15.0))
    assert np.isnan(res.model_rpm.sel(moisture=0.0, mass=15.0)).all()
    assert np.isfinite(res.model_rpm.sel(moisture=0.0, mass=10.0)).all()
    assert res.attrs["n_failed"] >= 2


def test_simulator_exception_is_a_failed_run(targets):
    class Raising(Counting):
        def __call__(self, p):
            if p.mass == 12.5 and p.dt_scale == 1.0:
                raise RuntimeError("LAMMPS: lost atoms")
            return super().__call__(p)

    res = calibrate(targets, Raising(SIM))
    reasons = [r for r in res.sim_reason.values if r]
    assert reasons and all("lost atoms" in r for r in reasons)


def test_thread_workers_give_the_same_answer(targets, result):
    res = calibrate(targets, SIM, workers=3)
    np.testing.assert_allclose(res.t_stall.values, result.t_stall.values)


@pytest.mark.slow
def test_dask_local_cluster(targets, result):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        res = calibrate(targets, SIM, client=client)
    np.testing.assert_allclose(res.t_stall.values, result.t_stall.values)
    np.testing.assert_allclose(res.ced.values, result.ced.values)


def test_dry_run_plans_without_running(tmp_path, targets):
    sim = Counting(SIM)
    rows = plan(targets, sim, cache=RunCache(tmp_path / "runs"))
    assert sim.calls == 0
    assert rows[0]["exact"] and not rows[0]["cached"]
    assert all(r["cost_s"] == pytest.approx(SIM.estimate_cost(r["params"])) for r in rows)
    assert len({(r["moisture"], r["mass"], r["point"]) for r in rows}) >= 27


def test_selection_is_configurable(targets):
    res = calibrate(
        targets, SIM, moistures=[0.0, 2.0], masses=[0.0, 10.0, 12.5], settings=Settings(max_runs=40)
    )
    assert list(res.moisture.values) == [0.0, 2.0]
    assert res.attrs["n_points"] == 2 * 3 * 3


def test_bad_selection_is_an_input_error(targets):
    from sandcal.errors import InputError

    with pytest.raises(InputError, match="moisture 0"):
        calibrate(targets, SIM, moistures=[2.0])
    with pytest.raises(InputError, match="pressure point"):
        calibrate(targets, SIM, points=[350.0])


def test_cache_key_covers_every_input():
    ident = SIM.identity()
    base = SimParams(10.0, 0.0, 0.2, 8.0, 1, 1.0)
    keys = {run_key(base, ident)}
    for change in (
        dict(mass=11.0),
        dict(ced=1.0),
        dict(period=0.21),
        dict(t_stall=8.1),
        dict(seed=2),
        dict(dt_scale=0.5),
    ):
        keys.add(run_key(SimParams(**{**base.as_dict(), **change}), ident))
    keys.add(run_key(base, {**ident, "noise_rpm": 1.0}))
    assert len(keys) == 8
    assert all(len(k) == 64 for k in keys)
    assert math.isfinite(SIM.estimate_cost(base))


def test_contact_rule_selects_masses_by_measured_regime(targets):
    from sandcal.calibrate import select_targets

    t = targets.copy()
    regime = np.full(t.rpm.shape, 0, dtype=np.int8)  # stalled
    regime[:, list(t.mass.values).index(10.0), 1, 0] = 2  # contact at 400 kPa, run 1
    t["regime"] = (
        t.rpm.dims,
        regime,
        {
            "flag_values": np.array([-1, 0, 1, 2, 3], np.int8),
            "flag_meanings": "no_reading stalled free_rotation contact initial_state",
        },
    )
    pr = select_targets(t, masses="contact", moistures=[0.0, 2.0])
    assert pr.masses == {0.0: [0.0, 10.0], 2.0: [0.0, 10.0]}


def test_moist_sand_faster_than_dry_model_is_flagged_at_the_lower_bound(targets):
    # 2 % targets 40 rpm above what the stand-in gives even without cohesion:
    # the best CED is 0, where a symmetric standard error means nothing
    t = targets.copy(deep=True)
    moist = t["moisture"] == 2.0
    heavy = t["mass"] > 0
    for name in ("rpm", "pooled_rpm"):
        t[name] = t[name].where(~(moist & heavy), t[name] + 40.0)
    out = calibrate(t, SIM)
    ced2 = float(out.ced.sel(moisture=2.0))
    assert ced2 <= 1e-3 * Settings().ced_max
    assert np.isnan(float(out.ced_se.sel(moisture=2.0)))
    flagged = json.loads(out.attrs["at_search_bound"])
    assert "ced 2 % (lower bound)" in flagged
    # the 4 % estimate is untouched by the flag and keeps its error
    assert float(out.ced_se.sel(moisture=4.0)) > 0


# --------------------------------------------------------------------------
# an interrupted run is not a failed run
# --------------------------------------------------------------------------
class Interrupting(Counting):
    """Stops the first run that *hit* selects from outside, once."""

    def __init__(self, sim, hit):
        super().__init__(sim)
        self.hit, self.done, self.seen = hit, False, []

    def __call__(self, p):
        self.seen.append(p)
        if not self.done and self.hit(p):
            self.done = True
            return SimResult("interrupted", reason="run: LAMMPS stopped from outside by SIGKILL")
        return super().__call__(p)


@pytest.mark.parametrize("workers", [1, 3])
def test_interrupted_run_stops_cleanly_and_is_run_again(tmp_path, targets, workers):
    from sandcal.errors import Interrupted

    cache = RunCache(tmp_path / "runs")
    sim = Interrupting(SIM, lambda p: p.mass == 10.0)
    with pytest.raises(Interrupted, match="stopped from outside.*SIGKILL") as info:
        calibrate(targets, sim, cache=cache, workers=workers)
    assert isinstance(info.value, KeyboardInterrupt)  # resumable, like Ctrl-C
    hit = next(p for p in sim.seen if p.mass == 10.0)
    assert run_key(hit, SIM.identity()) not in RunCache(tmp_path / "runs")  # not cached
    assert all(p.dt_scale == 1.0 for p in sim.seen)  # not retried at a smaller step
    # the runs that finished are cached and not repeated; the interrupted one is
    calls = []

    class Recorder(Counting):
        def __call__(self, p):
            calls.append(p)
            return super().__call__(p)

    res = calibrate(targets, Recorder(SIM), cache=RunCache(tmp_path / "runs"), workers=workers)
    assert hit in calls and hit.dt_scale == 1.0
    finished = [p for p in sim.seen if p != hit]
    assert not set(finished) & set(calls)
    assert json.loads(res.attrs["failed_runs"]) == []
    assert "interrupted" not in set(res.sim_status.values)
    ref = calibrate(targets, SIM)
    np.testing.assert_allclose(res.t_stall.values, ref.t_stall.values)
    np.testing.assert_allclose(res.ced.values, ref.ced.values)


def test_lost_executor_future_is_an_interrupted_run(tmp_path, targets):
    """A Dask worker lost while it ran a simulation: the future raises (for
    Dask, KilledWorker); the run is interrupted, not failed."""
    from concurrent.futures import Future, ThreadPoolExecutor

    from sandcal.errors import Interrupted

    class KilledWorker(Exception):
        pass

    class LosingExecutor(ThreadPoolExecutor):
        lost = []

        def submit(self, fn, sim, params):
            if params.mass == 12.5 and not self.lost:
                self.lost.append(params)
                fut = Future()
                fut.set_exception(KilledWorker("worker tcp://10.0.0.7:4242 died"))
                return fut
            return super().submit(fn, sim, params)

    pool = LosingExecutor(max_workers=2)

    class Client:
        def get_executor(self, pure=False):
            return pool

    cache = tmp_path / "runs"
    try:
        with pytest.raises(Interrupted, match="KilledWorker: worker tcp"):
            calibrate(targets, SIM, cache=cache, client=Client())
    finally:
        pool.shutdown()
    (lost,) = LosingExecutor.lost
    assert not RunCache(cache).get(run_key(lost, SIM.identity()))
    res = calibrate(targets, SIM, cache=cache)
    assert json.loads(res.attrs["failed_runs"]) == []


def test_interrupted_result_is_never_cached(tmp_path):
    cache = RunCache(tmp_path)
    p = SimParams(10.0, 0.0, 0.2, 3.0)
    cache.put("k", p, {}, SimResult("interrupted", reason="SIGTERM"))
    assert cache.get("k") is None and len(cache) == 0


def test_dry_run_counts_the_verification_rounds_and_the_second_beds(tmp_path, targets):
    cache = RunCache(tmp_path / "runs")
    search = plan(targets, SIM, cache=cache)
    s = Settings(verify_rounds=2, verify_seeds=3)
    rows = plan(targets, SIM, cache=cache, settings=s)
    assert rows[: len(search)] == search  # the search's rows are unchanged
    extra = rows[len(search) :]
    problem = select_targets(targets, None, None, None, min_se=s.min_target_se)
    sand = [t for t in problem.targets if t.mass > 0]
    lo, hi = s.seed_band
    contact = [t for t in sand if lo * problem.base[t.point] <= t.rpm <= hi * problem.base[t.point]]
    assert 0 < len(contact) < len(sand)  # the stand-in campaign has both regimes
    # per round: every point with sand once, the contact points on two more beds
    assert len(extra) == 2 * (len(sand) + 2 * len(contact))
    assert {r["phase"] for r in extra} >= {"verify 1", "verify 2", "verify 2 bed 3"}
    assert all(not r["exact"] and not r["cached"] for r in extra)
    beds = {r["params"].seed for r in extra if r["phase"].endswith("bed 3")}
    assert beds == {s.seed + 2}
    assert "verification rows are the most it runs" in plan_table(rows)


def test_max_runs_zero_replays_the_cache_and_refuses_an_empty_one(standin_cli, capsys):
    """``--max-runs 0`` allows no new simulation but takes every run the cache
    holds: on the cache of a finished calibration it gives the same answer
    with 0 new runs; on an empty cache it stops with a clear message."""
    import xarray as xr

    from sandcal.cli import main

    processed, argv = standin_cli
    argv = [*argv, "--no-figures", "--moistures", "0,2", "--verify-rounds", "1"]
    assert main(argv) == 0
    with xr.open_dataset(processed / "calibration.nc") as ds:
        first = ds.load()
    assert main([*argv, "--max-runs", "0"]) == 0
    with xr.open_dataset(processed / "calibration.nc") as ds:
        again = ds.load()
    assert again.attrs["n_simulations_new"] == 0
    assert again.attrs["n_simulations_cached"] == first.attrs["n_simulations_new"]
    for name in ("period", "t_stall", "ced", "model_rpm"):
        np.testing.assert_allclose(again[name].values, first[name].values, equal_nan=True)
    capsys.readouterr()
    empty = processed.parent / "empty"
    empty.mkdir()
    (empty / "trendlines.nc").write_bytes(b"")
    argv_empty = [a if a != str(processed) else str(empty) for a in argv]
    assert main([*argv_empty, "--max-runs", "0"]) == 1
    err = capsys.readouterr().err
    assert "--max-runs 0 allows no new run" in err and "Traceback" not in err
    assert not (empty / "calibration.nc").exists()
