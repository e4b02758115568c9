"""Staged requests through the runner and its cache (a fake staged simulator,
no LAMMPS): keys per stage, all cache hits on a rerun, warm starts that hit
the cache, interrupted and failed stages, and the fallback without run_stages."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import pytest

from sandcal.calibrate.runner import RunCache, Runner, run_key
from sandcal.errors import Interrupted
from sandcal.seam import SimParams, SimResult

DRIVES = [(0.264774, 1.67892), (0.19005, 2.32073), (0.148107, 2.81277)]


def state_of(p: SimParams) -> str:
    return hashlib.sha256(json.dumps(p.as_dict(), sort_keys=True).encode()).hexdigest()[:16]


class FakeStaged:
    """rpm = 100 t_stall (+ 1 when warm); end state = hash of the params run."""

    def __init__(self, interrupt_at=None, fail_at=None):
        self.calls: list[list[SimParams]] = []
        self.states: set[str] = set()
        self.interrupt_at, self.fail_at = interrupt_at, fail_at

    def identity(self):
        return {"simulator": "fake-staged"}

    def estimate_cost(self, p):
        return 1.0

    def has_state(self, state):
        return state in self.states

    def __call__(self, p):
        return self.run_stages([p])[0]

    def run_stages(self, params):
        self.calls.append(list(params))
        out, start = [], params[0].start
        for p in params:
            q = replace(p, start=start)
            if q.t_stall == self.interrupt_at:
                out.append(SimResult("interrupted", reason="killed by SIGKILL"))
                break
            if q.t_stall == self.fail_at and q.dt_scale == 1.0:
                out.append(SimResult("failed", reason="Lost atoms"))
                break
            end = state_of(q)
            self.states.add(end)
            rpm = 100 * q.t_stall + (1.0 if q.start else 0.0)
            out.append(
                SimResult(
                    "ok",
                    rpm=rpm,
                    rpm_se=1.0,
                    steady=True,
                    extra={"end_state": end, "start": q.start},
                )
            )
            start = end
        return out


class FakeCold(FakeStaged):
    """The same model without run_stages (like the stand-in)."""

    run_stages = property()  # hasattr(sim, "run_stages") is False

    def __call__(self, p):
        self.calls.append([p])
        return SimResult("ok", rpm=100 * p.t_stall, rpm_se=1.0, steady=True)


def chain(mass=10.0):
    return [
        (SimParams(mass, 0.0, a, b, bulk_density=1550.0), {(0.0, mass, 300 + 100 * k)}, "dry")
        for k, (a, b) in enumerate(DRIVES)
    ]


def test_a_chain_runs_as_one_simulation_and_each_stage_is_cached_under_its_start(tmp_path):
    sim = FakeStaged()
    runner = Runner(sim, RunCache(tmp_path))
    recs = runner.run_chains([chain()])
    assert len(sim.calls) == 1 and len(sim.calls[0]) == 3
    assert [r.result.rpm for r in recs] == [
        100 * b + w for (_, b), w in zip(DRIVES, (0, 1, 1), strict=True)
    ]
    # stage k's key is that of its own params with start = the end of stage k - 1
    starts = ["", recs[0].result.extra["end_state"], recs[1].result.extra["end_state"]]
    assert [r.params.start for r in recs] == starts
    for rec, (p, tags, _) in zip(recs, chain(), strict=True):
        assert rec.key == run_key(replace(p, start=rec.params.start), sim.identity())
        assert rec.tags == tags and not rec.cached
    assert runner.n_new == 3 and len(RunCache(tmp_path)) == 3
    # a rerun (a fresh runner on the same cache) is all cache hits
    again = Runner(FakeStaged(), RunCache(tmp_path))
    recs2 = again.run_chains([chain()])
    assert again.sim.calls == [] and all(r.cached for r in recs2)
    assert [r.key for r in recs2] == [r.key for r in recs]
    # a single warm start from stage 1's end state at the stage-2 drive is a hit
    warm = replace(chain()[1][0], start=recs[0].result.extra["end_state"])
    (hit,) = again.run([(warm, set(), "refine")])
    assert hit.cached and hit.key == recs[1].key


def test_a_longer_chain_runs_only_what_follows_the_cache(tmp_path):
    sim = FakeStaged()
    Runner(sim, RunCache(tmp_path)).run_chains([chain()[:2]])
    runner = Runner(sim, RunCache(tmp_path))
    recs = runner.run_chains([chain()])
    assert [r.cached for r in recs] == [True, True, False]
    assert len(sim.calls[-1]) == 1 and sim.calls[-1][0].start == recs[1].result.extra["end_state"]
    # when that end state is gone, the chain runs from its start again
    sim2 = FakeStaged()  # knows no states
    recs3 = Runner(sim2, RunCache(tmp_path / "other")).run_chains([chain()[:2]])
    cache = RunCache(tmp_path / "other")
    cache.root.joinpath(f"{recs3[1].key}.json").unlink()
    sim3 = FakeStaged()
    Runner(sim3, cache).run_chains([chain()[:2]])
    assert len(sim3.calls) == 1 and len(sim3.calls[0]) == 2 and sim3.calls[0][0].start == ""


def test_an_interrupted_stage_keeps_the_finished_ones_only(tmp_path):
    sim = FakeStaged(interrupt_at=DRIVES[1][1])
    runner = Runner(sim, RunCache(tmp_path))
    with pytest.raises(Interrupted, match="SIGKILL"):
        runner.run_chains([chain()])
    cache = RunCache(tmp_path)
    assert len(cache) == 1  # stage 1 only; nothing of stage 2, stage 3 never ran
    first = replace(chain()[0][0])
    assert cache.get(run_key(first, sim.identity())).ok
    # the next call starts from stage 1's end state and runs stages 2 and 3
    sim.interrupt_at = None
    recs = Runner(sim, RunCache(tmp_path)).run_chains([chain()])
    assert [r.cached for r in recs] == [True, False, False]
    assert [p.t_stall for p in sim.calls[-1]] == [DRIVES[1][1], DRIVES[2][1]]


def test_a_failed_stage_is_retried_and_the_chain_goes_on_from_its_start(tmp_path):
    sim = FakeStaged(fail_at=DRIVES[1][1])
    runner = Runner(sim, RunCache(tmp_path))
    recs = runner.run_chains([chain()])
    by = {(r.params.t_stall, r.params.dt_scale): r for r in recs}
    failed, retry = by[(DRIVES[1][1], 1.0)], by[(DRIVES[1][1], 0.5)]
    s1 = by[(DRIVES[0][1], 1.0)].result.extra["end_state"]
    assert failed.result.status == "failed" and retry.ok and retry.retry_of == failed.key
    assert failed.params.start == retry.params.start == s1
    third = by[(DRIVES[2][1], 1.0)]
    assert third.ok and third.params.start == s1  # the failed drive is skipped
    assert len(recs) == 4 and runner.n_new == 4


def test_without_run_stages_each_stage_runs_from_rest(tmp_path):
    sim = FakeCold()
    start = "0123456789abcdef"
    ch = [(replace(p, start=start if k == 0 else ""), t, s) for k, (p, t, s) in enumerate(chain())]
    recs = Runner(sim, RunCache(tmp_path)).run_chains([ch])
    assert [len(c) for c in sim.calls] == [1, 1, 1]
    assert all(c[0].start == "" for c in sim.calls)
    assert [r.key for r in recs] == [run_key(p, sim.identity()) for p, _, _ in chain()]


def test_a_chain_must_be_on_one_bed(tmp_path):
    ch = chain()
    ch[1] = (replace(ch[1][0], seed=2), ch[1][1], ch[1][2])
    with pytest.raises(ValueError, match="not on the bed"):
        Runner(FakeStaged(), RunCache(tmp_path)).run_chains([ch])


def test_chains_side_by_side_in_a_thread_pool(tmp_path):
    sim = FakeStaged()
    runner = Runner(sim, RunCache(tmp_path), workers=2)
    recs = runner.run_chains([chain(10.0), chain(12.5)])
    assert len(recs) == 6 and all(r.ok for r in recs) and len(sim.calls) == 2
    assert {r.params.mass for r in recs} == {10.0, 12.5}
