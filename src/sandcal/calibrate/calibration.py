"""The calibration end to end: select the targets, run the search, build the result."""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import replace

from ..seam import SimParams, SimResult
from .result import _pooled, assemble
from .runner import RunCache, Runner
from .search import State, Theta, plan_phases, replicates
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
    if not any(r.ok for r in st.records()):
        from ..errors import WorkError

        raise WorkError(
            f"no simulation to calibrate on: --max-runs {settings.max_runs} allows no new run "
            "and the run cache holds none of those the search asks for"
            if settings.max_runs <= 0
            else "every simulation failed (see the log for their reasons)"
        )
    st.refresh()
    verify(st, runner)
    if settings.dem_polish:
        from .dem_slopes import polish

        polish(st)
    if settings.dem_errors:
        from .dem_slopes import run_slopes

        st.dem_slopes = run_slopes(st)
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
    these).

    The answer is the verified parameters whose runs fit the experiment best
    (the lowest chi-square over the search's points with the bulk-density
    priors, :func:`stage_chi2`, summed): the
    last round's when they fit no worse than an earlier round's, since a round
    whose response jumps (a stall, a cleared channel) can fit worse than the
    one before it. The parameters stay those the chosen runs were made at
    (``st.theta_fixed``), so the table is the model at the reported answer,
    and the surrogate and DEM noise are those refitted after that round, so
    the errors are those a calibration stopped there reports;
    ``st.verify_round`` is that round (1, 2, ...) and ``st.verify_moved``
    [1/min] how far that surrogate would still move the points (the largest
    change of a predicted rpm): more than the tolerance means the search has
    not converged, which the summary says.

    A round whose runs fit worse than the best so far is followed (when a
    round is left, and even when the surrogate calls it converged: converged
    there means only that the refit would not leave a worse place) by a
    *backtrack* (``Settings.backtrack_step``): the step from the best round
    to the worse one did not pay off, so the next round is run part of the
    way along it, :func:`blend` of the two rounds' parameters, not at the
    refitted optimum (which, after a round that jumped, lies further along
    the failed step as often as not: step 16 of ``docs/calibration.md``).
    A backtrack that fits worse again halves the step again.

    A moist stage that a complete set of the search's own runs fits clearly
    better than every round so far, but at a drive too far from the current
    one for :func:`combine` to take it, has that set's bed run again at the
    current drive in the next round (:func:`rerun_sets`,
    ``Settings.rerun_sets``): where the response jumps the refitted surrogate
    is the worse guide, and the runs that fitted are the better one.

    After two or more rounds each moisture may take its CED and bulk density
    from the round whose runs fit it best, where the rounds' drives agree at
    its points (:func:`combine`), or from a complete set of the search's own
    runs of that stage at one bed (:func:`run_sets`); ``st.verified_at`` then
    holds, per moisture, the parameters its table runs were made at."""
    rounds = []  # (theta, moved, surrogate, DEM noise) of each verification round
    chi2, by_stage, backtracks, reruns, tried = [], [], [], {}, set()
    for k in range(st.settings.verify_rounds):
        reqs = st.unverified()
        if not reqs or not runner.can_run([r[0] for r in reqs]):
            break
        log.info("verify: %d points at the final parameters", len(reqs))
        theta_v = st.theta
        seeds = _seed_requests(st, reqs)
        st.run(reqs + [r for r, _ in seeds], desc="verify at the final parameters")
        st.link_replicates(seeds)
        st.refresh()
        moved = _moved(st, theta_v)
        rounds.append((theta_v, moved, st.S, st.sigma))
        by_stage.append(_chi2_at(st, theta_v))
        chi2.append(sum(by_stage[-1].values()))
        best = chi2.index(min(chi2))
        backtrack = best != len(chi2) - 1 and st.settings.backtrack_step > 0
        if backtrack and k + 1 < st.settings.verify_rounds:
            step = st.settings.backtrack_step
            st.theta = blend(rounds[best][0], theta_v, step)
            backtracks.append(len(rounds) + 1)
            log.info(
                "verify: round %d fits worse than round %d (chi-square %.1f against %.1f): "
                "the next round goes %.3g of the way from round %d's parameters to round %d's",
                len(rounds),
                best + 1,
                chi2[-1],
                chi2[best],
                step,
                best + 1,
                len(rounds),
            )
        changed = []
        if k + 1 < st.settings.verify_rounds and st.settings.rerun_sets:
            changed = rerun_sets(st, [r[0] for r in rounds], by_stage, tried)
            for m in changed:
                reruns.setdefault(m, []).append(len(rounds) + 1)
        if moved <= st.settings.tol_sigma * st.sigma and not backtrack and not changed:
            log.info("verify: converged (the refit moves no point by more than %.1f rpm)", moved)
            break
    if not rounds:
        return
    best = len(rounds) - 1
    if min(chi2) < chi2[best]:
        best = chi2.index(min(chi2))
        log.info(
            "verify: round %d fits best (chi-square %.1f against %.1f for round %d, the last)",
            best + 1,
            chi2[best],
            chi2[-1],
            len(rounds),
        )
    n = len(rounds)
    sets = run_sets(st, [r[0] for r in rounds]) if st.settings.combine_tol > 0 else []
    # the candidates: the rounds, then the run sets (index n on), each set
    # competing by its chi-square plus the margin
    thetas = [r[0] for r in rounds] + [x[0] for x in sets]
    per = by_stage + [x[2] for x in sets]
    margin = [{m: c + set_margin(st.settings, m) for m, c in x[2].items()} for x in sets]
    choice, drift = combine(st, thetas, by_stage + margin, best)
    theta_v, moved, st.S, st.sigma = rounds[
        max((r for r in choice.values() if r < n), default=best)
    ]
    if set(choice.values()) != {best}:
        theta_v = combined(thetas, choice)
        log.info(
            "verify: the answer combines the rounds per moisture (%s; chi-square %.1f "
            "against %.1f for round %d; the drives differ by %.1f rpm at most)",
            ", ".join(
                f"{m:g} % from " + (f"round {r + 1}" if r < n else f"the runs of {sets[r - n][1]}")
                for m, r in sorted(choice.items())
            ),
            sum(per[r][m] for m, r in choice.items()),
            chi2[best],
            best + 1,
            drift,
        )
    st.theta, st.theta_fixed, st.verify_moved = theta_v, True, moved
    st.verified_at = {m: thetas[r] for m, r in choice.items()}
    st.verify_round, st.verify_chi2 = choice.get(min(choice, default=0.0), best) + 1, chi2
    st.verify_stages = {m: r + 1 if r < n else 0 for m, r in choice.items()}
    st.verify_stage_sets = {
        m: {"runs": sets[r - n][1], "chi2": per[r][m]} for m, r in choice.items() if r >= n
    }
    st.verify_stage_chi2 = [dict(c) for c in by_stage]
    st.verify_combine_drift = drift
    st.verify_backtracks = [b for b in backtracks if b <= len(rounds)]
    st.verify_set_reruns = {
        m: [r for r in rs if r <= len(rounds)] for m, rs in reruns.items() if min(rs) <= len(rounds)
    }
    tol = st.settings.tol_sigma * st.sigma
    if moved > tol:
        log.warning(
            "verification: the refitted surrogate would still move a point by %.1f rpm "
            "(tolerance %.1f): not converged; the result is the best verified parameters",
            moved,
            tol,
        )


def rerun_sets(st: State, rounds: list, by_stage: list, tried: set | None = None) -> list[float]:
    """Before a further verification round: for each moist stage whose best
    complete run set of the search (:func:`run_sets`) beats every round so far
    (*rounds*, their parameters; *by_stage*, their chi-square per stage) by
    the likelihood-ratio margin (:func:`set_margin`), but whose drive differs
    from the current one (``st.theta``, the next round's) by more than
    :func:`combine` allows, put that set's CED and bulk density into
    ``st.theta``, so that the next round runs its bed at the current drive.
    A bed is run again once: *tried* holds ``(moisture, ced, bulk)`` of those
    already chosen (and is added to). Returns the moistures so changed."""
    tried = set() if tried is None else tried
    if st.S is None or not rounds or st.settings.combine_tol <= 0:
        return []
    tol = st.settings.combine_tol * st.sigma
    sets = run_sets(st, rounds)
    out = []
    for m in sorted({k[0] for k in st.active})[1:]:
        best = min((c.get(m, math.inf) for c in by_stage), default=math.inf)
        cands = [
            (chi[m] + set_margin(st.settings, m), th, lab) for th, lab, chi in sets if m in chi
        ]
        cands = [c for c in cands if c[0] < best and _bed(m, c[1]) not in tried]
        if not cands:
            continue
        score, th, label = min(cands, key=lambda c: c[0])
        gap = _drive_gap(st, m, th, st.theta)
        if gap <= tol:  # combine can take the set as it stands
            continue
        bulk = dict(st.theta.bulk)
        bulk.pop(m, None)
        bulk.update({m: th.bulk[m]} if m in th.bulk else {})
        st.theta = replace(st.theta, ced={**st.theta.ced, m: th.ced[m]}, bulk=bulk)
        tried.add(_bed(m, th))
        out.append(m)
        log.info(
            "verify: the runs of %s fit the %g %% stage better than every round (chi-square "
            "%.1f with the margin, against %.1f) at a drive %.1f rpm away: the next round runs "
            "that bed at the current drive",
            label,
            m,
            score,
            best,
            gap,
        )
    return out


def _bed(moisture: float, theta: Theta) -> tuple:
    """A moist stage's bed in *theta*: ``(moisture, CED, bulk density or None)``."""
    return moisture, theta.ced.get(moisture), theta.bulk.get(moisture)


def blend(a: Theta, b: Theta, step: float) -> Theta:
    """The parameters *step* of the way from *a* to *b*: each one
    ``a + step (b - a)`` (a parameter only one of them has keeps its value)."""

    def mix(x: dict, y: dict) -> dict:
        out = dict(y) | dict(x)
        for k in x.keys() & y.keys():
            out[k] = x[k] + step * (y[k] - x[k])
        return out

    return Theta(
        t_stall=mix(a.t_stall, b.t_stall),
        period=mix(a.period, b.period),
        ced=mix(a.ced, b.ced),
        bulk=mix(a.bulk, b.bulk),
    )


def stage_chi2(st: State, moisture: float | None = None) -> dict:
    """Chi-square of the runs at ``st.theta`` against the experiment, per
    stage (moisture [%] -> its sum): the sum over the stage's points of
    ((model - experiment) / sigma)^2, the model the mean over the point's
    runs at ``st.theta`` (:meth:`State.seed_runs`; the surrogate's value where
    it has none, e.g. a failed run) and sigma the search's own
    (:meth:`State.weights`); plus, where the stage's bulk density is
    calibrated, its prior's ``z^2`` (``Settings.bulk_prior_z``), as in the
    search's objective, so that a bed far from its measured density pays for
    it. With *moisture*, that stage only."""
    y, _, sig = st.weights()
    total = {}
    for key in sorted(st.active):
        if key not in y or moisture not in (None, key[0]):
            continue
        runs, drift = st.seed_runs(key)
        if runs and drift == 0.0:
            model = _pooled(runs)[0]  # the table's value
        elif st.S is not None:
            params = st.theta.params(*key, st.settings.seed, *st.settings.run_inputs(key[0]))
            model = st.predict(key, params)
        else:
            continue
        total[key[0]] = total.get(key[0], 0.0) + ((model - y[key]) / sig[key]) ** 2
    for m in total:
        if st.settings.bulk_calibrated(m) and m in st.theta.bulk:
            total[m] += st.settings.bulk_prior_z(m, st.theta.bulk[m]) ** 2
    return total


def run_sets(st: State, rounds: list) -> list[tuple[Theta, str, dict]]:
    """Complete sets of the search's own runs of a moist stage at one bed,
    other than the verification rounds' (*rounds*, their parameters): every
    point with sand of the stage run at one CED and bulk density, each point
    at one drive (e.g. the search's first round of that stage). Each is
    ``(theta, runs, chi2)``: the parameters the runs were made at (the drive
    theirs), the search phase that made them, and ``{moisture: chi-square}``
    of the stage (:func:`stage_chi2`).

    Such a set verifies its bed as a verification round does, so
    :func:`combine` may take a stage's answer from it, under the same guard:
    its drive and the reported one must agree at the stage's points. The
    surrogate steers the search, but where the response jumps (a cohesive bed
    that stalls the paddle at one drive and lets it cut a free channel at the
    next) it predicts a new bed badly (``benchmarks/surrogate.md``), and an
    early run set can fit far better than every later round. A set must beat
    the rounds by a likelihood-ratio margin (:func:`set_margin`): among many
    sets near the answer, the lowest chi-square is partly their noise."""
    sets, out = st.settings, []
    moist = sorted({k[0] for k in st.active})[1:]  # the lowest moisture sets the drive
    for m in moist:
        keys = [k for k in sorted(st.active) if k[0] == m and k[1] > 0]
        beds: dict = {}
        for r in st.records():
            p = r.params
            if not r.ok or r.replicate_of or p.dt_scale != 1.0 or p.start or p.mass <= 0:
                continue
            for key in r.tags & set(keys):
                drives = beds.setdefault((p.ced, p.bulk_density), {}).setdefault(key[2], set())
                drives.add((p.period, p.t_stall))
        pts = sorted({k[2] for k in keys})
        own = [[th.params(*k, sets.seed, *sets.run_inputs(m)) for k in keys] for th in rounds]
        for (ced, bulk), by_pt in sorted(beds.items()):
            options = [sorted(by_pt.get(pt, ())) for pt in pts]
            if not all(options) or math.prod(len(o) for o in options) > 8:
                continue
            for combo in itertools.product(*options):
                theta = Theta(
                    t_stall={pt: d[1] for pt, d in zip(pts, combo, strict=True)},
                    period={pt: d[0] for pt, d in zip(pts, combo, strict=True)},
                    ced={m: ced},
                    bulk={m: bulk} if sets.bulk_calibrated(m) else {},
                )
                at = [theta.params(*k, sets.seed, *sets.run_inputs(m)) for k in keys]
                runs = [st.record_at(params) for params in at]
                if at in own or any(r is None or not r.ok for r in runs):
                    continue
                stages = [r.stage for r in runs]
                label = (
                    f"'{max(set(stages), key=stages.count)}' (CED {ced:g} J/m^3, {bulk:g} kg/m^3)"
                )
                out.append((theta, label, _chi2_at(st, theta, m)))
    return out


def _chi2_at(st: State, theta: Theta, moisture: float | None = None) -> dict:
    """:func:`stage_chi2` (of the stage at *moisture*, when given) with
    ``st.theta`` set to *theta* for the call (the runs and weights are looked
    up at it), then restored."""
    saved, st.theta = st.theta, theta
    try:
        return stage_chi2(st, moisture)
    finally:
        st.theta = saved


def set_margin(settings: Settings, moisture: float) -> float:
    """How much lower a run set's chi-square must be than a round's for
    :func:`combine` to take it: the 95 % quantile of the chi-square of the
    stage's own parameters (the CED, and the bulk density where it is
    calibrated), the likelihood-ratio test of the set against the round."""
    from scipy.stats import chi2

    return float(chi2.ppf(0.95, 1 + int(settings.bulk_calibrated(moisture))))


def combine(st: State, thetas: list, by_stage: list, best: int) -> tuple[dict, float]:
    """The verification round each stage's answer comes from: moisture [%] ->
    round index, and the largest drive difference of the choice [1/min].

    The stages share only the drive (period and stall torque per pressure);
    the CED and bulk density of a moisture move only its own points. The
    drive is that of the lowest moisture's round (the dry stage's, which sets
    it, :func:`combined`). Another moisture may take its CED and bulk density
    from another round, whose runs then stand for the combination, when that
    round's drive and the reported one agree at its points: putting the one
    in the other's place moves none of its predicted rpm by more than
    ``Settings.combine_tol`` of the DEM noise. The choice minimizes the total
    chi-square over the assignments allowed; *best* (the best single round)
    wins ties."""
    stages = sorted(by_stage[best])
    choice = {m: best for m in stages}
    tol = st.settings.combine_tol * st.sigma
    if len(thetas) < 2 or tol <= 0 or st.S is None or not stages:
        return choice, 0.0
    n = len(thetas)
    gap = {
        (m, a, b): _drive_gap(st, m, thetas[a], thetas[b]) if a != b else 0.0
        for m in stages[1:]
        for a in range(n)
        for b in range(n)
    }
    log.info(
        "verify: putting one round's drive in place of another's moves a moisture's predicted "
        "rpm by at most %s (moisture, round-drive, a run set counted as a round after the "
        "verification rounds; rounds combine within %.1f rpm)",
        ", ".join(f"{m:g} % {a + 1}-{b + 1}: {g:.1f}" for (m, a, b), g in gap.items() if a != b),
        tol,
    )

    def total(assign):
        return sum(by_stage[r].get(m, math.inf) for m, r in zip(stages, assign, strict=True))

    low, drift = total([best] * len(stages)), 0.0
    for assign in itertools.product(range(n), repeat=len(stages)):
        g = max(
            (gap[m, r, assign[0]] for m, r in zip(stages[1:], assign[1:], strict=True)), default=0.0
        )
        if g <= tol and total(assign) < low:
            choice, low, drift = dict(zip(stages, assign, strict=True)), total(assign), g
    return choice, drift


def combined(thetas: list, choice: dict) -> Theta:
    """The parameters of a per-stage *choice* (:func:`combine`): the drive of
    the lowest moisture's round (the dry stage's, which sets it), each
    moisture's CED and bulk density from its own round."""
    drive = thetas[choice[min(choice)]]
    ced, bulk = dict(drive.ced), dict(drive.bulk)
    for m, r in choice.items():
        ced[m] = thetas[r].ced.get(m, 0.0)
        bulk.pop(m, None)
        if m in thetas[r].bulk:
            bulk[m] = thetas[r].bulk[m]
    return Theta(dict(drive.t_stall), dict(drive.period), ced, bulk)


def _drive_gap(st: State, moisture: float, a: Theta, b: Theta) -> float:
    """The largest change of a predicted rpm over the points with sand at
    *moisture* when round *a*'s drive is replaced by round *b*'s [1/min]."""
    swapped = replace(a, t_stall=b.t_stall, period=b.period)
    return _largest_change(st, a, swapped, moisture)


def _seed_requests(st: State, reqs) -> list:
    """Bed-seed replicates of the verification requests in contact
    (``Settings.verify_seeds``), each with the parameters of the run it
    replicates."""
    out = []
    for params, tags, _ in reqs:
        if st.settings.verify_seeds > 1 and st.in_contact(next(iter(tags)), params):
            out += st.bed_requests(params, tags, "verify seeds")
    return out


def _moved(st: State, theta_v) -> float:
    """The largest change of a predicted rpm over the points with sand between
    the current optimum ``st.theta`` and *theta_v* [1/min]."""
    return _largest_change(st, st.theta, theta_v)


def _largest_change(st: State, a: Theta, b: Theta, moisture: float | None = None) -> float:
    """The largest change of a predicted rpm between parameters *a* and *b*
    over the points with sand (at *moisture* only, when given) [1/min]."""
    sets = st.settings
    change = 0.0
    for key in sorted(st.active):
        if key[1] > 0 and moisture in (None, key[0]):
            p_a = a.params(*key, sets.seed, *sets.run_inputs(key[0]))
            p_b = b.params(*key, sets.seed, *sets.run_inputs(key[0]))
            change = max(change, abs(st.predict(key, p_a) - st.predict(key, p_b)))
    return change
