"""The calibration end to end: select the targets, run the search, build the result."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable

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
    for _ in range(settings.verify_rounds):
        reqs = st.unverified()
        if not reqs or runner.budget_left() <= 0:
            break
        log.info("verify: %d points at the final parameters", len(reqs))
        runner.run(reqs, desc="verify at the final parameters")
        st.refresh()
    log.info(
        "calibration used %d new simulations (%d from the cache)",
        runner.n_new,
        sum(r.cached for r in runner.records.values()),
    )
    return st, time.perf_counter() - t0
