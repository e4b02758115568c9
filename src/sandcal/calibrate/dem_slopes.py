"""The moist CEDs' errors from the DEM's own slopes, for a bed of known
height (``Settings.dem_errors``, ``sandcal calibrate --dem-errors`` with
``--fixed-bulk-density``).

The linear errors (:func:`~.uncertainty.parameter_errors`) take the slope of
the rpm against the CED from the surrogate, and the bootstrap
(:func:`~.uncertainty.bootstrap_errors`) widens them by the surrogate's
prediction error, which says little about the CED itself. This check asks
the DEM instead. After the verification, each moist point with sand is run on
the answer's bed with the CED moved to either side of the answer's by ``h =
max(CED_STEP_MIN, CED_STEP_REL * CED)`` (a central difference; where the CED
is below ``h``, the forward three-point difference at ``CED, CED + h, CED +
2 h``, whose first run is the answer's own). Each slope ``g_i = sum_k w_k
rpm_k`` carries the DEM noise ``sigma`` of its runs, ``sigma^2 sum_k w_k^2``,
which would inflate the information ``g_i^2``; that expected part is taken
off:

    F = sum_i (g_i^2 - sigma^2 sum_k w_ik^2) / s_i^2,   se(CED) = 1 / sqrt(F),
    s_i^2 = se_i^2 + sigma^2 / n_i,

with ``se_i`` the target's error and ``n_i`` the beds its table value is the
mean of (``State.weights``), ``F`` at least 0 (none: no error), the drive held
at the answer (the dry stage sets it), and the error scaled as the linear
ones are by ``sqrt(max(1, reduced chi^2))`` of the stage. A point whose runs
mix a stalled paddle and a turning one is left out (a jump carries no linear
information, and must not decide the fit on its own), and so is one stalled
in every run (it has no slope, nor the noise the correction takes off).

Only where the bulk density is not calibrated. Where it is, the CED and the
bed height trade along a valley, the CED's error rests on how little the
two slopes' patterns over the points differ, and noise in the DEM's slopes
makes them differ more: on the analytic stand-in, with the bulk density
calibrated, the two-parameter version of this check gave a CED error 2.1 and
1.7 times too small at 3 rpm of run noise (and 4.6 times too small with a
one-sided step, from the curvature alone). A moisture whose bulk density is
calibrated keeps the surrogate's error.

Cost: two runs per moist point with sand (36 for the study's 18 moist
points; one fewer where the forward difference reuses the answer's run);
they are cached like every other run and are listed in ``calibration.nc`` as
stage ``dem slopes``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np

from .settings import is_stalled

log = logging.getLogger(__name__)

CED_STEP_MIN = 5000.0  # the least CED step h [J/m^3]
CED_STEP_REL = 0.5  # h relative to the answer's CED
STAGE = "dem slopes"
POLISH_STAGE = "dem polish"
POLISH_MIN_MOVE = 0.1  # a polish smaller than this fraction of the CED step is not run
POLISH_ROUNDS = 2  # at most; a further round only where the last move reached its span's edge
BEDS_STAGE = "dem polish beds"  # the further beds of the polished points in contact


def nodes(x0: float, h: float, lo: float = 0.0) -> list[float]:
    """The three CEDs of the stencil about *x0* (:func:`stencil`): central
    ``x0 - h, x0, x0 + h`` where ``x0 - h >= lo``, else forward ``x0, x0 + h,
    x0 + 2 h``. The polish's span is the first to the last."""
    return [x0 - h, x0, x0 + h] if x0 - h >= lo else [x0, x0 + h, x0 + 2 * h]


def stencil(x0: float, h: float, lo: float = 0.0, at: float | None = None):
    """``(x, weight)`` of the derivative at *x0* from values at *x*: central
    (``x0 -+ h``) where ``x0 - h >= lo``, else forward three-point. With *at*
    (a polished answer, :func:`polish`), the derivative at *at* of the
    parabola through the three CEDs ``x0 - h, x0, x0 + h`` (or the forward
    ones), which needs no run beyond those the polish made."""
    xs = nodes(x0, h, lo)
    if at is not None and at != x0:
        return list(zip(xs, derivative_weights(xs, at), strict=True))
    if xs[0] < x0:  # central
        return [(xs[0], -0.5 / h), (xs[2], 0.5 / h)]
    return list(zip(xs, (-1.5 / h, 2.0 / h, -0.5 / h), strict=True))


def derivative_weights(xs, x: float) -> list[float]:
    """Weights ``w_k`` with ``sum w_k f(xs_k)`` the derivative at *x* of the
    parabola through the three points ``(xs_k, f(xs_k))`` (Lagrange)."""
    x0, x1, x2 = xs
    return [
        ((x - x1) + (x - x2)) / ((x0 - x1) * (x0 - x2)),
        ((x - x0) + (x - x2)) / ((x1 - x0) * (x1 - x2)),
        ((x - x0) + (x - x1)) / ((x2 - x0) * (x2 - x1)),
    ]


def slope(values: list[tuple[float, float]]) -> tuple[float, float] | None:
    """The derivative ``sum w rpm`` from ``(weight, rpm)`` pairs and its noise
    factor ``sum w^2`` (its variance over the DEM noise's); None for a stencil
    that mixes a stalled paddle and a turning one (a jump, not a slope) and
    for one stalled in every run (no slope, and no noise to take off either)."""
    if any(is_stalled(r) for _, r in values):
        return None
    return sum(w * r for w, r in values), sum(w * w for w, _ in values)


def ced_error(rows, sigma: float) -> float:
    """The CED's standard error from *rows* ``(g, noise factor, s2)``
    (:func:`slope`, the point's variance in the fit) and the DEM noise
    *sigma* [rpm]; inf when the slopes carry no information beyond noise."""
    F = sum((g * g - sigma**2 * q) / s2 for g, q, s2 in rows)
    return 1.0 / math.sqrt(F) if F > 0 else math.inf


def interpolate(xs, ys, x: float) -> float:
    """The DEM's rpm at CED *x* from its runs ``ys`` at the CEDs ``xs`` of one
    point's stencil and answer (three, sorted): the quadratic through them,
    at least 0; piecewise linear where one of them stalled (a jump, which a
    parabola would swing across)."""
    if any(is_stalled(y) for y in ys):
        return float(max(0.0, np.interp(x, xs, ys)))
    (x0, x1, x2), (y0, y1, y2) = xs, ys
    val = (
        y0 * (x - x1) * (x - x2) / ((x0 - x1) * (x0 - x2))
        + y1 * (x - x0) * (x - x2) / ((x1 - x0) * (x1 - x2))
        + y2 * (x - x0) * (x - x1) / ((x2 - x0) * (x2 - x1))
    )
    return float(max(0.0, val))


def profile_minimum(points, n_grid: int = 401) -> tuple[float, float]:
    """The CED where the DEM's interpolated rpm (:func:`interpolate`) fits one
    moisture's targets best, within the span of its runs: *points* ``[(xs,
    ys, target rpm, s2)]`` with the same ``xs`` (the stencil and the answer);
    returns ``(ced, chi-square there)``, the chi-square with the points'
    variances *s2*."""
    xs = points[0][0]
    grid = [xs[0] + (xs[-1] - xs[0]) * i / (n_grid - 1) for i in range(n_grid)]

    def chi2(x):
        return sum((interpolate(xp, yp, x) - y) ** 2 / s2 for xp, yp, y, s2 in points)

    best = min(grid, key=chi2)
    return best, chi2(best)


def _plan(st, every: bool = False):
    """Per moist point with sand whose bulk density is not calibrated (*every*:
    and those whose is, the bed held at the answer's): its key and the stencil
    ``[(params, weight), ...]`` of its CED slope. Where :func:`polish` moved
    the CED, the stencil is the one it ran, about the CED it moved from, and
    the weights are the derivative at the new one."""
    sets, plan = st.settings, []
    for m in sorted(x for x in st.problem.moistures if x > 0 and x in st.wet_open):
        th = st.verified_at.get(m, st.theta)
        if m in th.bulk and not every:
            log.info("DEM slopes: not at %g %%, whose bulk density is calibrated", m)
            continue
        ced = th.ced.get(m, 0.0)
        centre = st.dem_polish.get(m, {}).get("centre", ced)
        h = max(CED_STEP_MIN, CED_STEP_REL * centre)
        inputs = (sets.seed, *sets.run_inputs(m))
        for key in sorted(k for k in st.active if k[0] == m and k[1] > 0):
            runs = [
                (replace(th, ced={**th.ced, m: x}).params(*key, *inputs), w)
                for x, w in stencil(centre, h, at=ced)
            ]
            plan.append((key, runs))
    return plan


def profile_points(st, m: float, plan) -> list:
    """``[(key, xs, ys, target rpm, s2)]`` of moisture *m*'s points in *plan*
    (:func:`_plan`): the CEDs of each point's stencil runs and its answer's,
    sorted, their rpm, its target and its variance in the profile (its
    target's error and one bed's DEM noise); a point with a missing or
    failed run is left out."""
    sets = st.settings
    th = st.verified_at.get(m, st.theta)
    inputs = (sets.seed, *sets.run_inputs(m))
    targets = {(t.moisture, t.mass, t.point): t for t in st.problem.targets}
    pts = []
    for key, runs in plan:
        if key[0] != m:
            continue
        answer = th.params(*key, *inputs)  # its CED as run (rounded, as the stencil's)
        recs = {p.ced: st.record_at(p) for p, _ in runs}
        recs.setdefault(answer.ced, st.record_at(answer))
        if any(r is None or not r.ok for r in recs.values()):
            continue
        xs, t = sorted(recs), targets[key]
        pts.append((key, xs, [recs[x].result.rpm for x in xs], t.rpm, t.se**2 + st.sigma**2))
    return pts


def polish(st, profiles: dict | None = None, rounds: int = POLISH_ROUNDS) -> dict:
    """Up to *rounds* rounds of :func:`polish_round`, a further one only at
    the moistures whose last move was kept and reached its stencil's span
    (one round moves a CED at most one step; ``benchmarks/dem_slopes.md``:
    at step 20's 4 % answer a second round took the 36 points from 14.1 /
    46.3 to 12.0 / 28.1 rpm). Returns and stores (``State.dem_polish``) per
    moisture the first round's ``from`` and ``chi2_before``, the last kept
    round's ``to`` and ``chi2_after``, ``kept`` (any round kept),
    ``rounds`` (how many ran) and ``centre``, the last stencil's centre
    (where ``--dem-errors`` takes its slope's runs)."""
    done, only = {}, None
    for _ in range(max(1, rounds)):
        st.dem_polish = {}  # each round's stencil about the current CED
        moves = polish_round(st, profiles, only)
        for m, v in moves.items():
            prev = done.get(m)
            if prev is None:
                done[m] = {**v, "rounds": 1}
            elif v["kept"]:
                done[m] = {**v, "from": prev["from"], "chi2_before": prev["chi2_before"],
                           "rounds": prev["rounds"] + 1}  # fmt: skip
            else:
                done[m] = {**prev, "centre": v["centre"], "rounds": prev["rounds"] + 1}
        only = {m for m, v in moves.items() if v["kept"] and _at_edge(v)}
        if not only:
            break
    st.dem_polish = done
    polish_beds(st, done)
    return done


def polish_beds(st, moves: dict) -> int:
    """The further bed seeds (``Settings.verify_seeds``) of the polished
    points in contact, so that after a polish the table pools as many beds at
    a moist point as the verification did (``State.seed_runs``) and its error
    is the DEM noise of their mean. A point is in contact where its polished
    run turned at ``Settings.seed_band`` of the no-sand rpm at its pressure
    (the regime whose bed-to-bed scatter is largest,
    ``benchmarks/noise_floor.md``): the DEM's own rpm decides, not the
    surrogate, whose CED the polish has left. Only at the moistures whose
    move was kept; each bed names the run it replicates. Returns the number
    of beds asked for."""
    sets = st.settings
    if sets.verify_seeds <= 1:
        return 0
    reqs = []
    for m in sorted(m for m, v in moves.items() if v.get("kept")):
        th = st.verified_at.get(m, st.theta)
        inputs = (sets.seed, *sets.run_inputs(m))
        for key in sorted(k for k in st.active if k[0] == m and k[1] > 0):
            p, free = th.params(*key, *inputs), st.problem.base.get(key[2], math.nan)
            rec = st.record_at(p)
            if rec is None or not rec.ok or not sets.in_seed_band(rec.result.rpm, free):
                continue
            reqs += st.bed_requests(p, {key}, BEDS_STAGE)
    if not reqs:
        return 0
    log.info("DEM polish: %d further beds of the polished points in contact", len(reqs))
    st.run([r for r, _ in reqs], desc="DEM polish beds")
    st.link_replicates(reqs)
    return len(reqs)


def _at_edge(move: dict) -> bool:
    """Whether a polish *move* ended within 10 J/m^3 of its stencil's span
    (:func:`nodes`: ``centre -+ step``, or ``centre .. centre + 2 step`` for a
    forward stencil at a small CED)."""
    lo, _, hi = nodes(move["centre"], move["step"])
    return move["to"] >= hi - 10.0 or (lo > 0.0 and move["to"] <= lo + 10.0)


def polish_round(st, profiles: dict | None = None, only=None) -> dict:
    """Move each moist CED to where the DEM's own runs fit best, the drive and
    the bed held at the answer (``Settings.dem_polish``).

    The surrogate, with one CED coefficient for every mass, can be blind to a
    CED whose effect changes sign with the mass (``benchmarks/dem_slopes.md``).
    So each moist point is run at the CEDs of its slope stencil (the runs
    ``--dem-errors`` makes); the parabola through its three runs
    (:func:`interpolate`: the stencil's and the answer's) predicts its rpm
    between them, and the CED that fits the moisture's targets best within
    that span (:func:`profile_minimum`, each point's variance its target's
    error and one bed's DEM noise) is run at every point. The move is kept
    only where those runs fit better than the answer's (the chi-square of
    each set of runs, each point's variance the target's and the DEM noise of
    the beds it pooled), so a polish never makes the fit worse. Returns and
    stores (``State.dem_polish``) ``{moisture: {"from", "to", "chi2_before",
    "chi2_after", "kept"}}``; a move smaller than ``POLISH_MIN_MOVE`` of the
    stencil's step is not run. Only after a verification (``State.theta_fixed``:
    without one the reported answer is the surrogate's solve, which would
    undo the move). *profiles*, a dict, receives each moisture's
    :func:`profile_points` (for a benchmark's table)."""
    if not st.theta_fixed:
        log.warning("DEM polish: not run; it needs a verified answer (--verify-rounds 1 or more)")
        return {}
    plan, sets = _plan(st, every=True), st.settings
    if only is not None:  # a further round: those moistures only
        plan = [(key, runs) for key, runs in plan if key[0] in only]
    reqs = [(p, set(), STAGE) for _, runs in plan for p, _ in runs]
    # the answer's own run, where no verification round made it
    for key, _ in plan:
        th = st.verified_at.get(key[0], st.theta)
        answer = th.params(*key, sets.seed, *sets.run_inputs(key[0]))
        if st.record_at(answer) is None:
            reqs.append((answer, {key}, POLISH_STAGE))
    if not reqs:
        return {}
    _run(st, reqs, "DEM polish")
    targets = {(t.moisture, t.mass, t.point): t for t in st.problem.targets}
    _, _, sig = st.weights()
    for m in sorted({key[0] for key, _ in plan}):
        th = st.verified_at.get(m, st.theta)
        c0 = th.ced.get(m, 0.0)
        inputs = (sets.seed, *sets.run_inputs(m))
        pts = profile_points(st, m, plan)
        if profiles is not None:
            profiles[m] = pts
        if not pts:
            continue
        best, _ = profile_minimum([p[1:] for p in pts])
        best = round(best, -1)  # a CED to 10 J/m^3
        h = max(CED_STEP_MIN, CED_STEP_REL * c0)
        if abs(best - c0) <= POLISH_MIN_MOVE * h:
            log.info("DEM polish: %g %% stays at CED %.0f J/m^3 (the runs fit best there)", m, c0)
            continue
        new = replace(th, ced={**th.ced, m: best})
        # every point of the moisture, so that its table is the model at the new CED
        moved = [(key, new.params(*key, *inputs)) for key, _ in plan if key[0] == m]
        st.run([(p, {key}, POLISH_STAGE) for key, p in moved], desc="DEM polish")
        before = after = 0.0
        for key, p in moved:
            rec, runs = st.record_at(p), st.seed_runs(key)[0]
            if rec is None or not rec.ok or not runs:
                break
            y = targets[key].rpm
            before += (sum(r.result.rpm for r in runs) / len(runs) - y) ** 2 / sig[key] ** 2
            after += (rec.result.rpm - y) ** 2 / (targets[key].se ** 2 + st.sigma**2)
        else:
            kept = after < before
            st.dem_polish[m] = {
                "from": c0, "to": best, "chi2_before": before, "chi2_after": after, "kept": kept,
                "centre": c0, "step": h,
            }  # fmt: skip
            log.info("DEM polish: %g %% CED %.0f -> %.0f J/m^3, chi-square of its runs %.1f -> "
                     "%.1f: %s", m, c0, best, before, after,
                     "kept" if kept else "not kept")  # fmt: skip
            if kept:
                st.theta = replace(st.theta, ced={**st.theta.ced, m: best})
                if m in st.verified_at:
                    st.verified_at[m] = new
            continue
        log.warning("DEM polish: a run at %g %% failed or was not made (--max-runs); the CED "
                    "stays at %.0f J/m^3", m, c0)  # fmt: skip
    return st.dem_polish


def _run(st, reqs, what: str) -> None:
    """Run the stencils' requests *reqs* (cached), warning where the run
    budget leaves no room for them."""
    if not st.runner.can_run([r[0] for r in reqs]):
        log.warning("%s: the run budget (--max-runs) leaves no room for its %d runs",
                    what, len(reqs))  # fmt: skip
    log.info("%s: %d runs on the answer's beds, the CED moved", what, len(reqs))
    st.run(reqs, desc="DEM slopes")


def run_slopes(st) -> dict:
    """Run the stencils of every moist point with a fixed bulk density
    (cached) and return each moisture's rows for :func:`ced_error`:
    ``{moisture: [(g, noise factor, s2), ...]}``, ``s2`` the point's variance
    in the fit (``State.weights``). A point with a failed run or a jump is
    left out."""
    plan = _plan(st)
    reqs = [(p, set(), STAGE) for _, runs in plan for p, _ in runs]
    if not reqs:
        return {}
    _run(st, reqs, "DEM slopes")
    _, _, sig = st.weights()
    out = {}
    for key, runs in plan:
        recs = [(st.record_at(p), w) for p, w in runs]
        if any(r is None or not r.ok for r, _ in recs):
            continue
        got = slope([(w, r.result.rpm) for r, w in recs])
        if got is not None:
            out.setdefault(key[0], []).append((*got, sig[key] ** 2))
    return out


def slope_errors(st, rows: dict, chi: dict) -> dict:
    """``{("ced", m): se}`` from the DEM slopes' *rows* (:func:`run_slopes`),
    each scaled by ``sqrt(max(1, chi[m]))``."""
    return {
        ("ced", m): ced_error(rr, st.sigma) * math.sqrt(max(1.0, chi.get(m, 1.0)))
        for m, rr in rows.items()
    }
