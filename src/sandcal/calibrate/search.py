"""The search: solving the three stages on the surrogate, and the loop of
phases that decides which simulations to run.

Stages 1 and 2 are solved jointly (the drive period is eliminated analytically
for every trial stall torque), stage 3 per moisture. A point is simulated
again only when the surrogate says the parameters moved it by more than the
DEM noise tolerance.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..seam import SimParams
from .runner import Record, Runner, make_params
from .settings import BED_SCATTER_DOF, Settings, bed_density, omega, soft_l1
from .staged import chain_requests
from .surrogate import BULK_STEP, SURROGATES, Surrogate
from .targets import Problem

log = logging.getLogger(__name__)


def period_for(base_rpm: float, t_stall: float, c: float) -> float:
    """Drive period [s] that gives the no-sand speed *base_rpm* [1/min].

    From ``w_b = w0 / (1 + c w0 / T_stall)``: ``period = 2 pi (1/w_b - c/T_stall)``.
    """
    wb = omega(base_rpm)
    return 2 * math.pi * (1.0 / wb - c / t_stall)


def _minimize_1d(f, lo, hi, n_scan=48):
    """Minimize *f* on [lo, hi]: scan the (cheap, surrogate) objective, then Brent."""
    from scipy.optimize import minimize_scalar

    xs = np.linspace(lo, hi, n_scan)
    fs = np.array([f(x) for x in xs])
    i = int(np.argmin(fs))
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, n_scan - 1)]
    if b - a <= 0:
        return float(xs[i])
    res = minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": 1e-10 * (hi - lo)})
    return float(res.x) if res.fun <= fs[i] else float(xs[i])


@dataclass
class Theta:
    t_stall: dict
    period: dict
    ced: dict
    bulk: dict = field(default_factory=dict)  # calibrated bulk density per moisture [kg/m^3]

    def params(self, tgt_moisture, mass, point, seed, bulk_density=0.0, sand=(), kappa=0.0):
        """The run at a target, with the calibrated bulk density where there is
        one (rounded to BULK_STEP), else *bulk_density* (the input), and the
        moisture's sand contact settings *sand* (``Settings.sand_for``). With a
        bed mass law (*kappa* != 0, ``Settings.mass_exponent``) the bed's own
        density is ``bed_density(bulk, mass, kappa)``, rounded to BULK_STEP."""
        calibrated = tgt_moisture in self.bulk
        if calibrated:
            bulk_density = self.bulk[tgt_moisture]
        if calibrated or kappa:  # an input without a law keeps its value (and its cache keys)
            bulk_density = BULK_STEP * round(bed_density(bulk_density, mass, kappa) / BULK_STEP)
        return make_params(
            mass,
            self.ced.get(tgt_moisture, 0.0),
            self.period[point],
            self.t_stall[point],
            seed,
            bulk_density=bulk_density,
            sand=sand,
        )


def solve(
    problem: Problem,
    S: Surrogate | None,
    y: dict,
    ybase: dict,
    sig: dict,
    settings: Settings,
    theta0: Theta | None,
    wet_open: set,
    local: bool = False,
    ced_hi: float | None = None,
) -> Theta:
    """Solve stages 1+2 (jointly) and 3 on the surrogate.

    *ced_hi* is the upper limit of the CED search (``Settings.ced_limit``, the
    trust region); ``None``: ``settings.ced_max``.

    *y* maps ``(moisture, mass, point)`` to target rpm, *ybase* point to the
    reference no-sand rpm, *sig* ``(moisture, mass, point)`` to the total
    standard error used as weight.
    """
    pts = problem.points
    if S is None or S.n == 0:
        t = {p: settings.t_stall_guess for p in pts}
        per = {p: period_for(ybase[p], t[p], S.c(p) if S else 0.0) for p in pts}
        bulk = {m: settings.bulk_for(m) for m in problem.moistures if settings.bulk_calibrated(m)}
        return Theta(t, per, {m: 0.0 for m in problem.moistures}, bulk)
    dry = [k for k in y if k[0] == 0.0 and k[1] > 0]
    ced, bulk = {0.0: 0.0}, {}
    if dry and settings.bulk_calibrated(0.0):
        b0 = theta0.bulk.get(0.0) if theta0 is not None else None
        t_stall, period, bulk[0.0] = solve_dry_bulk(
            S, y, ybase, sig, settings, pts, dry, theta0, b0 if local else None
        )
    else:
        b = settings.bulk_for(0.0)
        t_stall, period, _ = solve_dry(S, y, ybase, sig, settings, pts, dry, b, theta0, local)
        if settings.bulk_calibrated(0.0):
            bulk[0.0] = b
    for mo in problem.moistures:
        if mo == 0.0:
            continue
        keys = [k for k in y if k[0] == mo and k[1] > 0]
        if not keys:
            ced[mo] = 0.0
            if settings.bulk_calibrated(mo):
                bulk[mo] = settings.bulk_for(mo)
            continue
        th0 = None
        if local and theta0 is not None:
            th0 = (theta0.ced[mo], theta0.bulk.get(mo, settings.bulk_for(mo)))
        ced[mo], b = solve_wet(S, y, sig, settings, mo, keys, period, t_stall, th0, ced_hi)
        if b is not None:
            bulk[mo] = b
    return Theta(t_stall, period, ced, bulk)


def solve_dry(S, y, ybase, sig, settings, pts, dry, b0, theta0=None, local=False, n_scan=48):
    """Stages 1+2 at the dry bulk density *b0*: per point the stall torque that
    minimizes the dry points' chi^2 with the period eliminated by (2).

    Returns ``(t_stall, period, chi2)``: dicts by point and the summed chi^2."""
    t_stall, period, tot = {}, {}, 0.0
    for p in pts:
        c = S.c(p)
        keys = [k for k in dry if k[2] == p]
        rho = {k: settings.bed_density(0.0, k[1], b0) for k in keys}  # each bed's own density
        lo = max(c * omega(ybase[p]) * 1.02, 1e-6)
        tmax = (
            max(S.torque0(0.0, k[1], 0.0, rho[k]) for k in keys) if keys else settings.t_stall_guess
        )
        hi = max(lo * 10, 20.0 * tmax, 4 * settings.t_stall_guess)

        def obj(x, p=p, c=c, keys=keys, rho=rho):
            t = math.exp(x)
            per = period_for(ybase[p], t, c)
            return sum(
                ((S.rpm(0.0, k[1], 0.0, per, t, p, rho[k]) - y[k]) / sig[k]) ** 2 for k in keys
            )

        if local and theta0 is not None:
            x0 = math.log(theta0.t_stall[p])
            x = _minimize_1d(obj, max(x0 - 0.15, math.log(lo)), x0 + 0.15, n_scan=7)
        elif keys:
            x = _minimize_1d(obj, math.log(lo), math.log(hi), n_scan=n_scan)
        else:
            x = math.log(settings.t_stall_guess)
        t_stall[p] = math.exp(x)
        period[p] = period_for(ybase[p], t_stall[p], c)
        tot += obj(x) if keys else 0.0
    return t_stall, period, tot


def solve_dry_bulk(S, y, ybase, sig, settings, pts, dry, theta0=None, b_near=None):
    """Stages 1+2 with the dry bulk density calibrated (``calibrate_dry_bulk``):
    the bed height of the dry sand is one parameter shared by every point, so
    the per-point stall-torque solves are nested in a 1-D search over
    ``u = log(bulk / prior)`` within ``bulk_bounds``, with the Gaussian prior
    ``((bulk - prior) / (bulk_prior_rel prior))^2`` added to the chi^2.

    *b_near*: search only near it (the error propagation), each stall torque
    near *theta0*'s. Returns ``(t_stall, period, bulk)``."""
    prior = settings.bulk_for(0.0)
    ulo, uhi = (math.log(v) for v in settings.bulk_bounds)
    local = b_near is not None and theta0 is not None
    n_inner = 24

    def inner(u):
        b = prior * math.exp(u)
        return solve_dry(S, y, ybase, sig, settings, pts, dry, b, theta0, local, n_scan=n_inner)

    def obj(u):
        return inner(u)[2] + settings.bulk_prior_z(0.0, prior * math.exp(u)) ** 2

    if local:
        u0 = math.log(b_near / prior)
        u = _minimize_1d(obj, max(u0 - 0.05, ulo), min(u0 + 0.05, uhi), n_scan=5)
    else:
        u = _minimize_1d(obj, ulo, uhi, n_scan=15)
    t_stall, period, _ = inner(u)
    return t_stall, period, prior * math.exp(u)


def wet_objective(S, y, sig, settings, mo, keys, period, t_stall):
    """Stage 3's objective at moisture *mo*: ``f(ced, bulk)``, the soft-L1 sum
    over the points plus, where the bulk density is calibrated, its Gaussian
    prior ``((bulk - prior) / (bulk_prior_rel prior))^2``."""

    def f(e, b):
        tot = sum(
            soft_l1(
                (
                    S.rpm(
                        mo,
                        k[1],
                        e,
                        period[k[2]],
                        t_stall[k[2]],
                        k[2],
                        settings.bed_density(mo, k[1], b),
                    )
                    - y[k]
                )
                / sig[k],
                settings.robust_scale,
            )
            for k in keys
        )
        if settings.bulk_calibrated(mo):
            tot += settings.bulk_prior_z(mo, b) ** 2
        return tot

    return f


def solve_wet(S, y, sig, settings, mo, keys, period, t_stall, th0=None, ced_hi=None):
    """Stage 3 at moisture *mo*: the CED [J/m^3] and, where it is calibrated,
    the bulk density [kg/m^3] (else None) minimizing :func:`wet_objective`.

    The CED is searched as ``x = log(1 + CED/100)`` on [0, log(1 + ced_hi/100)]
    (*ced_hi*: the trust region's limit, default ``settings.ced_max``),
    the bulk density as ``u = log(bulk/prior)`` within ``bulk_bounds``; a scan of
    the (cheap, surrogate) objective, then Nelder-Mead from its best point.
    *th0* ``(ced, bulk)``: search only near it (the error propagation)."""
    from scipy.optimize import minimize

    f = wet_objective(S, y, sig, settings, mo, keys, period, t_stall)
    prior = settings.bulk_for(mo)
    xmax = math.log1p(min(settings.ced_max, ced_hi or settings.ced_max) / 100.0)
    if not settings.bulk_calibrated(mo):
        b = prior

        def obj1(x):
            return f(100.0 * math.expm1(x), b)

        if th0 is not None:
            x0 = math.log1p(th0[0] / 100.0)
            x = _minimize_1d(obj1, max(x0 - 0.3, 0.0), min(x0 + 0.3, xmax), n_scan=7)
        else:
            x = _minimize_1d(obj1, 0.0, xmax)
        return 100.0 * math.expm1(x), None
    ulo, uhi = (math.log(v) for v in settings.bulk_bounds)

    def obj(v):
        x, u = min(max(v[0], 0.0), xmax), min(max(v[1], ulo), uhi)
        return f(100.0 * math.expm1(x), prior * math.exp(u))

    if th0 is not None:
        x0, u0 = math.log1p(th0[0] / 100.0), math.log(th0[1] / prior)
        xs = np.linspace(max(x0 - 0.3, 0.0), min(x0 + 0.3, xmax), 5)
        us = np.linspace(max(u0 - 0.05, ulo), min(u0 + 0.05, uhi), 5)
    else:
        xs, us = np.linspace(0.0, xmax, 24), np.linspace(ulo, uhi, 15)
    grid = [(obj((x, u)), x, u) for x in xs for u in us]
    _, x, u = min(grid)
    step = (xs[1] - xs[0] if xs.size > 1 else 0.1, us[1] - us[0] if us.size > 1 else 0.01)
    simplex = np.array([[x, u], [x + step[0], u], [x, u + step[1]]])
    res = minimize(
        obj,
        [x, u],
        method="Nelder-Mead",
        options={"initial_simplex": simplex, "xatol": 1e-4, "fatol": 1e-6, "maxiter": 400},
    )
    if res.fun <= obj((x, u)):
        x, u = res.x
    x, u = min(max(x, 0.0), xmax), min(max(u, ulo), uhi)
    return 100.0 * math.expm1(x), prior * math.exp(u)


def friction(records: list[Record], problem: Problem) -> dict:
    """Bearing friction ``c`` [N m s]: per point the median over the no-sand
    runs there (``c = T_stall (1/w - 1/w0)``), globally the median of the runs'
    friction torque over their speed.

    The median of every run, not the "latest" one: the records come in the
    order of their cache keys (hashes that change with the model code), so
    anything that picks one run by position would make the calibration depend
    on the code's hash. ``c`` is a constant of the motor model, so every
    no-sand run at a point measures the same number up to its noise."""
    vals = []
    at_point: dict = {}
    for r in records:
        if not r.ok:
            continue
        w = omega(r.result.rpm)
        if w > 1e-3 and math.isfinite(r.result.friction_torque):
            vals.append(r.result.friction_torque / w)
        if r.params.mass == 0 and w > 1e-3:
            w0 = 2 * math.pi / r.params.period
            c = r.params.t_stall * (1 / w - 1 / w0)
            for tag in r.tags:
                at_point.setdefault(tag[2], []).append(max(c, 0.0))
    out = {p: float(np.median(v)) for p, v in at_point.items()}
    if vals:
        out[None] = float(np.median(vals))
    elif out:
        out[None] = float(np.median(list(out.values())))
    return out


def dem_noise(records: list[Record], settings: Settings) -> float:
    """DEM noise of one run's rpm [1/min]: the larger of the runs' own standard
    errors, the seed-replicate scatter and the bed-to-bed scatter measured for
    the simulator (``settings.bed_scatter_rpm``); with ``settings.pool_noise``
    the last two pooled by their degrees of freedom."""
    se = [
        r.result.rpm_se
        for r in records
        if r.ok and r.params.mass > 0 and r.result.rpm > 0 and math.isfinite(r.result.rpm_se)
    ]
    reps = []
    by_key = {r.key: r for r in records}
    for r in records:
        if r.replicate_of and r.ok and r.replicate_of in by_key and by_key[r.replicate_of].ok:
            reps.append((r.result.rpm - by_key[r.replicate_of].result.rpm) ** 2 / 2)
    s = float(np.median(se)) if se else 0.0
    bed = settings.bed_scatter_rpm
    if settings.pool_noise and bed > 0:
        pooled = (sum(reps) + BED_SCATTER_DOF * bed**2) / (len(reps) + BED_SCATTER_DOF)
        return max(s, settings.min_noise_rpm, math.sqrt(pooled))
    if reps:
        s = max(s, math.sqrt(float(np.mean(reps))))
    return max(s, settings.min_noise_rpm, bed)


@dataclass
class State:
    problem: Problem
    settings: Settings
    runner: Runner
    active: set = field(default_factory=set)  # target keys (moisture, mass, point)
    wet_open: set = field(default_factory=set)
    theta: Theta | None = None
    S: Surrogate | None = None
    sigma: float = 0.0
    rounds: int = 0
    theta_fixed: bool = False  # verification: the reported answer is a verified theta
    predict_missing: bool = False  # multi-fidelity: a point without a run takes the surrogate's
    verify_moved: float = float("nan")  # how far the surrogate's optimum would still move [1/min]
    verify_round: int = 0  # the verification round whose parameters are the answer (1, 2, ...)
    verify_chi2: list = field(default_factory=list)  # each round's chi-square of its runs
    verify_backtracks: list = field(default_factory=list)  # the rounds that were backtracks
    verify_set_reruns: dict = field(default_factory=dict)  # moisture -> rounds that reran a set
    # verification: the parameters each moisture's table runs were made at (a
    # per-stage choice of rounds, calibration.combine), its round, each round's
    # chi-square per moisture, and the largest drive difference among them [1/min]
    verified_at: dict = field(default_factory=dict)
    verify_stages: dict = field(default_factory=dict)
    verify_stage_chi2: list = field(default_factory=list)
    verify_combine_drift: float = 0.0
    verify_stage_sets: dict = field(default_factory=dict)  # moisture -> its run set, chi2
    dem_slopes: dict = field(default_factory=dict)  # Settings.dem_errors: dem_slopes.run_slopes
    dem_polish: dict = field(default_factory=dict)  # Settings.dem_polish: dem_slopes.polish

    def records(self):
        """All runs in a canonical order (by cache key), so the surrogate and the
        solve do not depend on the order in which parallel runs finished; a rerun
        from the cache then retraces the same path and repeats nothing."""
        return [self.runner.records[k] for k in sorted(self.runner.records)]

    def refresh(self):
        self.theta_fixed, self.verified_at = False, {}
        self.S, self.sigma = self.fit(self.records())
        y, ybase, sig = self.weights()
        self.theta = solve(
            self.problem,
            self.S,
            y,
            ybase,
            sig,
            self.settings,
            self.theta,
            self.wet_open,
            ced_hi=self.ced_limit(),
        )

    def ced_limit(self) -> float:
        """The trust region's CED limit (``Settings.ced_limit``) from the runs
        with moist sand so far."""
        ceds = [
            r.params.ced for r in self.records() if r.ok and r.params.mass > 0 and r.params.ced > 0
        ]
        return self.settings.ced_limit(ceds)

    def fit(self, recs):
        """The surrogate and the DEM noise from the runs *recs*."""
        fr = friction(recs, self.problem)
        make = SURROGATES[self.settings.surrogate]
        S = make(recs, fr, self.settings.t_stall_guess) if recs else None
        return S, dem_noise(recs, self.settings)

    def weights(self):
        y = {
            (t.moisture, t.mass, t.point): t.rpm
            for t in self.problem.targets
            if t.moisture == 0.0 or t.moisture in self.wet_open
        }
        sig = {}
        for t in self.problem.targets:
            key = (t.moisture, t.mass, t.point)
            # a point run on n beds at the current parameters: the DEM noise of their mean
            n = len(self.seed_runs(key)[0]) if self.theta is not None and key in self.active else 0
            sig[key] = math.hypot(t.se, self.sigma / math.sqrt(max(n, 1)))
        return y, dict(self.problem.base), sig

    def predict(self, key, params: SimParams) -> float:
        mo, m, p = key
        return self.S.rpm(mo, m, params.ced, params.period, params.t_stall, p, params.bulk_density)

    def best_record(self, key):
        """The successful run at *key* closest (by the surrogate) to the current
        parameters, its predicted drift [1/min], or (None, inf); with a
        verified answer, to the parameters its runs at that moisture were made
        at (``verified_at``)."""
        theta = self.verified_at.get(key[0], self.theta) if self.theta_fixed else self.theta
        target = theta.params(*key, self.settings.seed, *self.settings.run_inputs(key[0]))
        best, drift = None, math.inf
        for r in self.records():
            if key not in r.tags or not r.ok or r.replicate_of:
                continue
            if r.key == self.runner.key(target) or r.params == target:
                return r, 0.0
            if self.S is None:
                continue
            d = abs(self.predict(key, target) - self.predict(key, r.params))
            if d < drift:
                best, drift = r, d
        return best, drift

    def seed_runs(self, key):
        """The runs the table pools at *key*: its closest run and, when that is
        at the current parameters, the bed-seed replicates run beside it there
        (``Settings.verify_seeds``); and the drift of the closest run."""
        rec, drift = self.best_record(key)
        if rec is None:
            return [], drift
        if drift > 0.0:
            return [rec], drift
        # a verification's bed replicates name the run they replicate (calibration.verify)
        same = [r for r in self.records() if r.ok and r.replicate_of == rec.key and key in r.tags]
        return [rec, *same], drift

    def in_contact(self, key, params) -> bool:
        """Whether the surrogate puts *key* at *params* in the regime whose
        bed-to-bed scatter is largest (contact and heavy contact: between
        ``Settings.seed_band`` of the no-sand rpm at that pressure;
        ``benchmarks/noise_floor.md``)."""
        free = self.problem.base.get(key[2], math.nan)
        if key[1] <= 0 or not (free > 0) or self.S is None:
            return False
        return self.settings.in_seed_band(self.predict(key, params), free)

    def failed_at(self, key, params):
        """Whether the run at *params* failed and so did its retry at half the
        time step (from rest, or as a stage of a staged run from any start)."""
        half = replace(params, dt_scale=params.dt_scale * 0.5)
        first = retry = None
        for r in self.runner.records.values():
            p = replace(r.params, start="")
            if p == params and not r.ok:
                first = r
            elif p == half and not r.ok:
                retry = r
        return first is not None and retry is not None

    def needed(self, only_missing=False):
        tol = self.settings.tol_sigma * self.sigma
        reqs = []
        for key in sorted(self.active):
            rec, drift = self.best_record(key)
            params = self.theta.params(*key, self.settings.seed, *self.settings.run_inputs(key[0]))
            if self.failed_at(key, params):
                continue
            if rec is None or (not only_missing and drift > tol):
                log.debug("needs a run: %s (drift %.1f > tol %.1f rpm)", key, drift, tol)
                reqs.append((params, {key}, "verify" if rec else "explore"))
        return reqs

    def unverified(self):
        """Requests at the current parameters for every point with sand whose
        closest run is not at them (the verification rounds,
        ``Settings.verify_rounds``): the surrogate's drift cannot see a
        response that jumps, so only a run at the parameters says what the
        model does there."""
        reqs = []
        for key in sorted(self.active):
            if key[1] <= 0:  # no sand: the motor formula, exact at any drive
                continue
            rec, drift = self.best_record(key)
            params = self.theta.params(*key, self.settings.seed, *self.settings.run_inputs(key[0]))
            if (rec is None or drift > 0.0) and not self.failed_at(key, params):
                reqs.append((params, {key}, "verify final"))
        return reqs

    def run(self, reqs: list, desc: str) -> None:
        """Run the requests ``(params, tags, stage)``: with ``Settings.staged``
        those on one bed as one staged run (:func:`chain_requests`)."""
        if not self.settings.staged:
            self.runner.run(reqs, desc=desc)
            return
        chains, singles = chain_requests(reqs)
        if chains:
            self.runner.run_chains(chains, desc=f"{desc} (staged)")
        if singles:
            self.runner.run(singles, desc=desc)

    def bed_requests(self, params: SimParams, tags, stage: str) -> list:
        """The further bed seeds (``Settings.verify_seeds``) of the run at
        *params*: ``[((params on seed + i, tags, stage), params), ...]``."""
        n = self.settings.verify_seeds
        return [((replace(params, seed=params.seed + i), set(tags), stage), params)
                for i in range(1, n)]  # fmt: skip

    def link_replicates(self, beds) -> None:
        """Mark each bed run of *beds* (:meth:`bed_requests`) as a replicate of
        its first run (``Record.replicate_of``), where both were made."""
        for (params, _, _), of in beds:
            rec, first = self.record_at(params), self.record_at(of)
            if rec is not None and first is not None:
                rec.replicate_of = first.key

    def record_at(self, params: SimParams):
        """The run at *params* (from rest, or a stage of a staged run), or None."""
        rec = self.runner.records.get(self.runner.key(params))
        if rec is not None:
            return rec
        for r in self.records():
            if replace(r.params, start="") == params:
                return r
        return None

    def converge(self, phase: str, only_missing=False, max_rounds=None):
        max_rounds = max_rounds or self.settings.max_rounds
        for _ in range(max_rounds):
            self.refresh()
            reqs = self.needed(only_missing)
            # requests for the same simulation (e.g. the no-sand run of all moistures) merge
            merged = {}
            for params, tags, stage in reqs:
                k = self.runner.key(params)
                if k in merged:
                    merged[k][1].update(tags)
                else:
                    merged[k] = (params, set(tags), f"{phase}:{stage}")
            if not merged or not self.runner.can_run([v[0] for v in merged.values()]):
                return
            log.info("%s: %d simulations", phase, len(merged))
            self.run(list(merged.values()), desc=phase)
            self.rounds += 1
            if only_missing:
                self.refresh()
                return


def plan_phases(problem: Problem):
    """The phases of the search: (name, target keys, explore-only, wet moisture).

    An explore phase runs only points that have no run yet (it sets the scale);
    the other phases iterate until no point drifts more than the tolerance.
    """
    pts = problem.points
    mid = pts[len(pts) // 2]
    dry_m = [m for m in problem.masses[0.0] if m > 0]
    dry = [(0.0, m, p) for m in dry_m for p in pts]
    nosand = [
        (mo, 0.0, p)
        for mo in problem.moistures
        for p in pts
        if any(t.moisture == mo and t.mass == 0 for t in problem.targets)
    ]
    phases = []
    if dry_m:
        phases.append(("stage 2 explore", [(0.0, dry_m[len(dry_m) // 2], mid)], True, None))
        phases.append(("stage 2 mid point", [k for k in dry if k[2] == mid], False, None))
        if len(pts) > 1:  # the speed dependence: the middle mass at the other pressures
            phases.append(
                (
                    "stage 2 speed",
                    [(0.0, dry_m[len(dry_m) // 2], p) for p in pts if p != mid],
                    True,
                    None,
                )
            )
    phases.append(("stages 1+2", dry + nosand, False, None))
    wet = [mo for mo in problem.moistures if mo > 0]
    for i, mo in enumerate(wet):
        wm = [m for m in problem.masses[mo] if m > 0]
        keys = [(mo, m, p) for m in wm for p in pts]
        if i == 0 and wm:
            phases.append((f"stage 3 explore {mo:g} %", [k for k in keys if k[2] == mid], True, mo))
        phases.append((f"stage 3 {mo:g} %", keys, False, mo))
    return phases


def replicates(st: State):
    """Seed replicates of the fastest non-stalled explore runs (DEM noise)."""
    base = [
        r
        for r in st.records()
        if r.ok and r.params.mass > 0 and r.result.rpm > 0 and not r.replicate_of and not r.retry_of
    ]
    base.sort(key=lambda r: -r.result.rpm)
    for i, src in enumerate(base[: st.settings.replicates]):
        p = replace(src.params, seed=src.params.seed + 1 + i)
        for rec in st.runner.run([(p, set(), "replicate")], desc="seed replicates"):
            if not rec.retry_of:
                rec.replicate_of = src.key
