"""The calibration end to end: select the targets, run the search, build the result."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import replace

from ..seam import SimParams, SimResult
from .result import assemble
from .runner import RunCache, Runner
from .search import State, plan_phases, replicates
from .settings import Settings
from .targets import select_targets

log = logging.getLogger(__name__)


def calibrate(
    targets,
    sim: Callable[[SimParams], SimResult],
    *,
    points: Iterable[float] | None = None,
    moistures: Iterable[float] | None = None,
    masses=None,
    cache: RunCache | str | None = None,
    workers: int = 1,
    client=None,
    settings: Settings | None = None,
    study=None,
):
    """Calibrate drive period, stall torque and CED against *targets*.

    Parameters
    ----------
    targets : xarray.Dataset
        Result of ``sandcal.fit.calibration_targets(trend, points)``.
    sim : callable
        ``sim(SimParams) -> SimResult`` with ``identity()`` and
        ``estimate_cost()``: the LAMMPS model or the analytic stand-in.
    points : iterable of float, optional
        Pressure points [kPa]; default: every point of *targets*.
    moistures, masses : optional
        Selection (see :func:`select_targets`); default: the study's 36 points.
    cache : RunCache or path, optional
        Run cache (``processed/cache/runs``); default in memory.
    workers : int
        Simulations run side by side (threads; each LAMMPS run is a subprocess).
    client : distributed.Client, optional
        Submit the simulations to this Dask cluster instead.
    settings : Settings, optional
    study : sandcal.io.labdata.Study, optional
        The study's own calibration (``read_study(labdata)``), stored beside the
        result for comparison.

    Returns
    -------
    xarray.Dataset
        Its variables are listed in :mod:`sandcal.calibrate.spec`.
    """
    st, wall_s = search(
        targets,
        sim,
        points=points,
        moistures=moistures,
        masses=masses,
        cache=cache,
        workers=workers,
        client=client,
        settings=settings,
    )
    return assemble(st, wall_s, study)


def search(
    targets,
    sim,
    *,
    points=None,
    moistures=None,
    masses=None,
    cache=None,
    workers: int = 1,
    client=None,
    settings: Settings | None = None,
) -> tuple[State, float]:
    """The search of :func:`calibrate` without the result: its final
    :class:`~sandcal.calibrate.search.State` and its wall time [s] (the start of
    a multi-fidelity calibration, :mod:`.multifidelity`)."""
    settings = settings or Settings()
    if not isinstance(cache, RunCache):
        cache = RunCache(cache)
    problem = select_targets(targets, points, moistures, masses, min_se=settings.min_target_se)
    runner = Runner(sim, cache, workers=workers, client=client, max_runs=settings.max_runs)
    st = State(problem, settings, runner)
    t0 = time.perf_counter()
    for i, (name, keys, explore, wet) in enumerate(plan_phases(problem)):
        st.active |= set(keys)
        if wet is not None:
            st.wet_open.add(wet)
        st.converge(
            name,
            only_missing=explore is True,
            max_rounds=explore if explore is not True and explore else None,
        )
        if i == 0 and settings.replicates > 0:
            replicates(st)
    st.converge("final check")
    st.refresh()
    verify(st, runner)
    log.info(
        "calibration used %d new simulations (%d from the cache)",
        runner.n_new,
        sum(r.cached for r in runner.records.values()),
    )
    return st, time.perf_counter() - t0


def verify(st: State, runner: Runner) -> None:
    """The verification rounds (``Settings.verify_rounds``): run every point
    with sand whose closest run is not at the current parameters, refit, and
    again, up to that many rounds; a round after which the refitted surrogate
    would move no point by more than the tolerance ends them (converged: a
    further round would rerun every point at parameters it cannot tell from
    these). After the last round the parameters stay those the last runs were
    made at (``st.theta_fixed``), so the table is the model at the reported
    answer; ``st.verify_moved`` [1/min] is how far the refitted surrogate's own
    optimum would still move the points (the largest change of a predicted
    rpm): more than the tolerance means the search has not converged, which
    the summary says."""
    theta_v, moved = None, math.nan
    for _ in range(st.settings.verify_rounds):
        reqs = st.unverified()
        if not reqs or runner.budget_left() <= 0:
            break
        log.info("verify: %d points at the final parameters", len(reqs))
        theta_v = st.theta
        seeds = _seed_requests(st, reqs)
        runner.run(reqs + [r for r, _ in seeds], desc="verify at the final parameters")
        for (params, _, _), of in seeds:
            rec = runner.records.get(runner.key(params))
            if rec is not None:
                rec.replicate_of = runner.key(of)
        st.refresh()
        moved = _moved(st, theta_v)
        if moved <= st.settings.tol_sigma * st.sigma:
            log.info("verify: converged (the refit moves no point by more than %.1f rpm)", moved)
            break
    if theta_v is None:
        return
    st.theta, st.theta_fixed, st.verify_moved = theta_v, True, moved
    tol = st.settings.tol_sigma * st.sigma
    if moved > tol:
        log.warning(
            "verification: the refitted surrogate would still move a point by %.1f rpm "
            "(tolerance %.1f): not converged; the result is the last verified parameters",
            moved,
            tol,
        )


def _seed_requests(st: State, reqs) -> list:
    """Bed-seed replicates of the verification requests in contact
    (``Settings.verify_seeds``), each with the parameters of the run it
    replicates."""
    out = []
    for params, tags, _ in reqs:
        key = next(iter(tags))
        if st.settings.verify_seeds > 1 and st.in_contact(key, params):
            for i in range(1, st.settings.verify_seeds):
                out.append(
                    ((replace(params, seed=params.seed + i), set(tags), "verify seeds"), params)
                )
    return out


def _moved(st: State, theta_v) -> float:
    """The largest change of a predicted rpm over the points with sand between
    the current optimum ``st.theta`` and *theta_v* [1/min]."""
    sets = st.settings
    moved = 0.0
    for key in sorted(st.active):
        if key[1] > 0:
            p_opt = st.theta.params(*key, sets.seed, sets.bulk_for(key[0]))
            p_v = theta_v.params(*key, sets.seed, sets.bulk_for(key[0]))
            moved = max(moved, abs(st.predict(key, p_opt) - st.predict(key, p_v)))
    return moved
