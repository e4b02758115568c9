"""Staged requests: the lab's protocol as one run, through the run cache.

A *chain* is a list of requests ``(params, tags, stage)`` on one bed (equal in
every field but ``period``, ``t_stall`` and ``start``), in the order the lab
steps the pressure. :func:`run_chains` runs each chain as one simulation
(``sim.run_stages``) when the simulator has it, and falls back to one call per
stage from rest (``start = ""``) when it has not.

Cache keys. Stage k of a chain is cached under the key of its own
:class:`~sandcal.seam.SimParams`, with ``start`` = the end state of stage
k - 1 (``extra["end_state"]``; the chain's first stage keeps its own
``start``). A rerun of a chain walks the cache stage by stage and runs only
what follows the last hit, from that hit's end state (or from the chain's
start again when that state is gone), and a single warm start from a
stage's end state is a cache hit of the next stage.

Failures. A stage that fails is cached and retried once at half the time step
from the same start, like any run; the rest of the chain goes on from that
same start (the failed drive is skipped). An interrupted stage is not cached;
the stages before it are, and :class:`~sandcal.errors.Interrupted` is raised
once the simulations under way have finished.
"""

from __future__ import annotations

import logging
import math
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, replace

from ..seam import SimParams, SimResult
from .runner import Record

log = logging.getLogger(__name__)

#: fields in which the stages of one chain may differ
STAGE_FIELDS = ("period", "t_stall", "start")

Request = tuple[SimParams, set, str]


@dataclass
class Job:
    """Stages still to run as one simulation; the first starts from ``start``."""

    stages: list[Request]
    start: str
    retry_of: str = ""  # a one-stage retry (at half the time step) of this record

    def params(self) -> list[SimParams]:
        first = replace(self.stages[0][0], start=self.start)
        return [first] + [replace(p, start="") for p, _, _ in self.stages[1:]]


def chain_requests(reqs: list) -> tuple[list, list]:
    """Split requests ``(params, tags, stage)`` into chains and single runs.

    Requests with sand that share a bed (every field but the drive) form one
    chain, ordered by increasing drive (decreasing period), as the lab steps the
    pressure; a bed with one request, and the no-sand runs, stay single runs."""
    beds: dict = {}
    for req in reqs:
        p = req[0]
        bed = (p.mass, p.ced, p.bulk_density, p.seed, p.dt_scale, p.start, p.sand)
        beds.setdefault(bed, []).append(req)
    chains, singles = [], []
    for bed, group in beds.items():
        if bed[0] > 0 and len(group) > 1:
            chains.append(sorted(group, key=lambda r: -r[0].period))
        else:
            singles.extend(group)
    return chains, singles


def check_chain(chain: list[Request]) -> None:
    """Raise ValueError unless every stage of *chain* is on the bed of the first."""
    if not chain:
        raise ValueError("a chain needs at least one stage")

    def bed(p: SimParams) -> dict:
        d = p.as_dict()
        return {k: v for k, v in d.items() if k not in STAGE_FIELDS}

    ref = bed(chain[0][0])
    for k, (p, _, _) in enumerate(chain[1:], start=2):
        if bed(p) != ref:
            raise ValueError(f"stage {k} of a chain is not on the bed of stage 1: {p}")


def safe_stages(sim, params: list[SimParams]) -> list[SimResult]:
    """``sim.run_stages(params)``; an exception becomes a failed first stage."""
    try:
        results = list(sim.run_stages(params))
    except Exception as exc:  # noqa: BLE001 - any simulator error is a failed run
        return [SimResult("failed", reason=f"{type(exc).__name__}: {exc}")]
    if not results or not all(isinstance(r, SimResult) for r in results):
        return [SimResult("failed", reason="simulator returned no stage results")]
    out = []
    for r in results[: len(params)]:
        if r.status == "ok" and not math.isfinite(r.rpm):
            r = replace(r, status="failed", reason=r.reason or "non-finite rpm")
        out.append(r)
        if not r.ok:
            break
    return out


def walk(runner, chain: list[Request]) -> tuple[list, list[Job]]:
    """The cached records of *chain* and the jobs that run the rest of it."""
    recs, jobs = [], []
    start = chain[0][0].start
    for i, (p, tags, stage) in enumerate(chain):
        q = replace(p, start=start)
        key = runner.key(q)
        rec = runner.records.get(key)
        if rec is None:
            rec = runner.cached(key, q, stage, tags)
        if rec is None:
            if start and start != chain[0][0].start and not _has_state(runner.sim, start):
                log.info("end state %s is gone: running the chain from its start again", start)
                return recs, [Job(list(chain), chain[0][0].start)]
            return recs, [*jobs, Job(list(chain[i:]), start)]
        rec.tags |= tags
        recs.append(rec)
        if rec.ok:
            start = rec.result.extra.get("end_state", "") or start
            continue
        pending: list = []
        recs.extend(runner._cached_retry(rec, pending))
        jobs += [Job([(r.params, r.tags, r.stage)], r.params.start, r.retry_of) for r in pending]
    return recs, jobs


def _has_state(sim, state: str) -> bool:
    check = getattr(sim, "has_state", None)
    return True if check is None else bool(check(state))


def finish(runner, job: Job, results: list[SimResult], bar) -> tuple[list, list[Job]]:
    """Record (and cache) the results of *job*; the jobs that follow from it."""
    recs, follow = [], []
    start = job.start
    for j, res in enumerate(results):
        p, tags, stage = job.stages[j]
        q = replace(p, start=start)
        rec = Record(runner.key(q), q, SimResult("pending"), False, stage, set(tags))
        rec.retry_of = job.retry_of
        retry = runner._finish(rec, res, bar)
        recs.append(rec)
        if retry is not None:
            follow.append(Job([(retry.params, retry.tags, retry.stage)], start, retry.retry_of))
        if res.interrupted:
            return recs, []
        if not rec.ok:
            rest = job.stages[j + 1 :]
            if rest:
                follow.append(Job(rest, start))
            return recs, follow
        start = res.extra.get("end_state", "")
        if not start and j + 1 < len(job.stages):
            log.warning("stage %d left no end state: the next stage starts from rest", j + 1)
    return recs, follow


def run_chains(runner, chains: list[list[Request]], desc: str = "staged simulations") -> list:
    """Run (or fetch from the cache) every stage of every chain; their records.

    See the module notes. The records come back chain by chain, retries after
    the stage they retry. The run budget counts stages.
    """
    from ..progress import progress

    for chain in chains:
        check_chain(chain)
    if not hasattr(runner.sim, "run_stages"):
        flat = [(replace(p, start=""), tags, stage) for ch in chains for p, tags, stage in ch]
        return runner.run(flat, desc=desc)
    out, jobs = [], []
    for chain in chains:
        recs, todo = walk(runner, chain)
        out += recs
        jobs += todo
    if not jobs:
        return out
    jobs = _within_budget(jobs, max(0, runner.budget_left()))
    bar = progress(total=sum(len(j.stages) for j in jobs), desc=desc, unit="run")
    t0 = time.perf_counter()
    try:
        out += _execute(runner, jobs, bar)
    finally:
        bar.close()
        runner.wall_s += time.perf_counter() - t0
    runner.raise_if_interrupted()
    return out


def _within_budget(jobs: list[Job], n_allowed: int) -> list[Job]:
    n = sum(len(j.stages) for j in jobs)
    if n <= n_allowed:
        return jobs
    log.warning("run budget reached: %d of %d planned stages skipped", n - n_allowed, n)
    out = []
    for j in jobs:
        if n_allowed <= 0:
            break
        out.append(Job(j.stages[:n_allowed], j.start, j.retry_of))
        n_allowed -= len(out[-1].stages)
    return out


def _execute(runner, jobs: list[Job], bar) -> list:
    """Run the jobs inline or side by side; follow-up jobs (retries, the rest
    of a chain after a failed stage) run as they come up."""
    out = []
    if runner.client is None and runner.workers == 1:
        queue = list(jobs)
        while queue and not runner.interrupted:
            job = queue.pop(0)
            recs, follow = finish(runner, job, safe_stages(runner.sim, job.params()), bar)
            out += recs
            queue[:0] = follow
        return out
    own = runner.client is None
    pool = ThreadPoolExecutor(runner.workers) if own else runner.client.get_executor(pure=False)
    pending = {}
    try:
        for job in jobs:
            pending[pool.submit(safe_stages, runner.sim, job.params())] = job
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                job = pending.pop(fut)
                try:
                    results = fut.result()
                except Exception as exc:  # noqa: BLE001 - the executor lost the run
                    results = [SimResult("interrupted", reason=f"{type(exc).__name__}: {exc}")]
                recs, follow = finish(runner, job, results, bar)
                out += recs
                if runner.interrupted:  # start nothing new; the runs under way finish
                    for f in [f for f in pending if own and f.cancel()]:
                        del pending[f]
                    continue
                for nxt in follow:
                    pending[pool.submit(safe_stages, runner.sim, nxt.params())] = nxt
    except BaseException:
        for fut in pending:
            fut.cancel()
        raise
    finally:
        if own:
            pool.shutdown(wait=not pending, cancel_futures=True)
    return out
