"""Three-stage calibration of the impeller model against the trendline targets.

The calibration receives a simulator callable (``sim(SimParams) -> SimResult``
with ``identity()`` and ``estimate_cost()``) and never imports the DEM model.

Stages (see ``docs/calibration.md`` for the full algorithm):

1. **Drive period per pressure** from the no-sand baseline. With the motor
   model ``T_m = T_stall (1 - w/w0)``, ``w0 = 2 pi/period`` and bearing friction
   ``c w``, the no-sand steady speed is ``w_b = w0 / (1 + c w0/T_stall)``, so
   ``period = 2 pi (1/w_b - c/T_stall)``. Stage 1 is solved *jointly* with
   stage 2: the period is eliminated analytically for every trial ``T_stall``.
2. **Stall torque per pressure** from dry sand (CED = 0): weighted least
   squares over the tested masses.
3. **CED per moisture**: weighted least squares over all masses and points.

The search never grids the simulator. Every run returns the steady sand torque
at its steady speed; a small monotone surrogate of the sand torque
``T_s(w; m, E) = A(m, E) (1 + beta w)`` (anchored per mass and moisture to the
runs made there) turns the torque balance into a closed-form rpm prediction
for any drive. The parameters are solved on the surrogate, simulations are run
at the solution, and a point is simulated again only when the surrogate says
the parameters moved it by more than the DEM noise tolerance.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import InputError
from .runcache import RunCache, run_key
from .simulation import SimParams, SimResult

log = logging.getLogger(__name__)

RAD_PER_RPM = 2.0 * math.pi / 60.0
M_REF = 10.0  # reference mass of the surrogate [kg]
CED_SCALE = 1.0e4  # CED scale of the surrogate [J/m^3]
BETA_MIN = -0.01  # lowest relative speed slope of the sand torque [s/rad]

#: The report's calibration (its chapter 5), printed for comparison only.
REPORT = {
    "period": {300.0: 0.20, 400.0: 0.15, 500.0: 0.11},
    "ced": {0.0: 0.0, 2.0: 5000.0, 4.0: 9000.0},
    "rms": 29.6,
    "max": 77.0,
}

#: The (moisture [percent], masses [kg]) the report calibrated: 36 points at 3 pressures.
REPORT_SELECTION = {
    0.0: (0.0, 10.0, 12.5, 15.0),
    2.0: (0.0, 7.5, 10.0, 12.5),
    4.0: (0.0, 7.5, 10.0, 12.5),
}


@dataclass
class Settings:
    """Knobs of the search.

    Parameters
    ----------
    t_stall_guess : float
        Starting stall torque [N m] (any order of magnitude works: stalled runs
        push the surrogate up).
    ced_max : float
        Upper bound of the CED search [J/m^3].
    tol_sigma : float
        A point is re-simulated when the parameters moved its predicted rpm by
        more than ``tol_sigma`` times the DEM noise; the default 1.96*sqrt(2)
        is the 95 % band of the difference of two runs that differ by noise only.
    min_noise_rpm : float
        Floor of the DEM noise estimate [1/min].
    min_target_se : float
        Floor of a target's standard error [1/min] (stalled targets have 0).
    max_runs : int
        Hard cap on new simulations in one call.
    max_rounds : int
        Cap on verification rounds per phase.
    replicates : int
        Seed replicates run to measure the DEM noise.
    seed : int
        Seed of the bed filling of every run (replicates use seed+1...).
    bulk_density : dict
        Bulk density of the sand per moisture content [kg/m^3] (moist sand
        bulks, so the same mass stands higher); it sets each run's bed height.
        Empty: the simulator's default. The CLI reads ``labdata/bulk_density.csv``.
    """

    t_stall_guess: float = 5.0
    ced_max: float = 1.0e5
    tol_sigma: float = 2.77
    min_noise_rpm: float = 0.5
    min_target_se: float = 1.0
    max_runs: int = 80
    max_rounds: int = 4
    replicates: int = 1
    seed: int = 1
    bulk_density: dict = field(default_factory=dict)

    def bulk_for(self, moisture: float) -> float:
        """Bulk density at *moisture* [kg/m^3], 0 (the simulator's default) if not given."""
        return float(self.bulk_density.get(float(moisture), 0.0))


# --------------------------------------------------------------------------
# targets
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    moisture: float
    mass: float
    point: float
    rpm: float
    se: float


@dataclass
class Problem:
    points: list[float]
    moistures: list[float]
    masses: dict[float, list[float]]
    targets: list[Target]
    base: dict[float, float]  # pooled reference no-sand rpm per point
    base_se: dict[float, float]
    base_run: dict  # (point, run) -> (rpm, se), per-run baselines (mean over moistures)
    base_session: dict = field(default_factory=dict)  # (moisture, point, run) -> (rpm, se)

    def by(self, moisture=None, mass_pos=None, point=None):
        out = []
        for t in self.targets:
            if moisture is not None and t.moisture != moisture:
                continue
            if point is not None and t.point != point:
                continue
            if mass_pos is not None and (t.mass > 0) != mass_pos:
                continue
            out.append(t)
        return out


def contact_masses(targets, moisture: float, points) -> list[float]:
    """Masses [kg] > 0 whose measured regime is ``contact`` (sand on the paddle and
    the shaft turning) at one of *points* in at least one run, from the targets'
    ``regime`` flags (CF ``flag_values``/``flag_meanings``)."""
    if "regime" not in targets:
        raise InputError("the targets hold no regime flags; select --masses explicitly")
    reg = targets["regime"]
    meanings = str(reg.attrs.get("flag_meanings", "")).split()
    values = list(np.atleast_1d(reg.attrs.get("flag_values", [])))
    if "contact" not in meanings or len(values) != len(meanings):
        raise InputError("the regime flags do not name 'contact'", value=meanings)
    code = float(values[meanings.index("contact")])
    r = reg.sel(moisture=moisture, method="nearest").sel(point=list(points), method="nearest")
    hit = (r == code).any(dim=[d for d in r.dims if d != "mass"])
    return [float(m) for m in r["mass"].values[hit.values] if m > 0]


def select_targets(
    targets,
    points: Iterable[float] | None = None,
    moistures: Iterable[float] | None = None,
    masses: Iterable[float] | dict | None = None,
    *,
    min_se: float = 1.0,
) -> Problem:
    """Pick the calibration points from a ``calibration_targets`` Dataset.

    Default selection: the report's (moistures 0/2/4 % with masses
    0/10/12.5/15 kg at 0 % and 0/7.5/10/12.5 kg at 2 and 4 %), restricted to
    what the data hold; where none of it is present, every moisture and mass
    with a valid line.
    """
    have_m = [float(x) for x in targets["moisture"].values]
    have_k = [float(x) for x in targets["mass"].values]
    pts = [float(p) for p in (points if points is not None else targets["point"].values)]
    missing = [p for p in pts if not np.any(np.isclose(targets["point"].values, p))]
    if missing:
        raise InputError("pressure point not in the targets", value=missing[0])
    if isinstance(masses, str):
        if masses != "contact":
            raise InputError("unknown mass selection rule (use 'contact')", value=masses)
        ms = [float(x) for x in (moistures if moistures is not None else have_m)]
        sel = {m: [0.0, *contact_masses(targets, m, pts)] for m in ms}
    elif isinstance(masses, dict):
        sel = {float(k): [float(x) for x in v] for k, v in masses.items()}
    elif moistures is None and masses is None:
        sel = {
            m: [k for k in ks if k in have_k] for m, ks in REPORT_SELECTION.items() if m in have_m
        }
        if not any(len(v) > 1 for v in sel.values()):
            sel = {m: list(have_k) for m in have_m}
    else:
        ms = [float(x) for x in (moistures if moistures is not None else have_m)]
        for m in ms:
            if m not in have_m:
                raise InputError("moisture not in the targets", value=m)
        if masses is None:
            sel = {m: list(REPORT_SELECTION.get(m, have_k)) for m in ms}
        else:
            sel = {m: [float(x) for x in masses] for m in ms}
    for m, ks in sel.items():
        for k in ks:
            if k not in have_k:
                raise InputError(f"mass not in the targets at {m:g} %", value=k)
    if 0.0 not in sel:
        raise InputError("stage 2 needs dry sand: moisture 0 % must be selected", value=sorted(sel))
    if 0.0 not in have_k:
        raise InputError("stage 1 needs the no-sand (mass 0) lines", value=have_k)

    out = []
    pooled = targets["pooled_rpm"]
    pooled_se = targets["pooled_rpm_se"]
    kept = {}
    for m, ks in sel.items():
        kept[m] = []
        for k in sorted(set(ks) | {0.0}):
            ok_any = False
            for p in pts:
                y = float(pooled.sel(moisture=m, mass=k, point=p, method="nearest"))
                s = float(pooled_se.sel(moisture=m, mass=k, point=p, method="nearest"))
                if not math.isfinite(y):
                    continue
                s = max(s if math.isfinite(s) else 0.0, min_se)
                out.append(Target(m, k, p, y, s))
                ok_any = True
            if ok_any:
                kept[m].append(k)
    base, base_se, base_run, base_session = {}, {}, {}, {}
    for p in pts:
        b = targets["baseline_ref_rpm"].sel(point=p, method="nearest")
        bs = targets["baseline_ref_rpm_se"].sel(point=p, method="nearest")
        base[p] = float(b)
        base_se[p] = max(float(bs) if math.isfinite(float(bs)) else 0.0, 1e-6)
        if not math.isfinite(base[p]):
            raise InputError("no pooled baseline (mass-0 line) at this point", value=p)
        br = targets["baseline_rpm"].sel(point=p, method="nearest")
        brs = targets["baseline_rpm_se"].sel(point=p, method="nearest")
        for mo in kept:
            for r in targets["run"].values:
                v = float(br.sel(run=r, moisture=mo, method="nearest"))
                vs = float(brs.sel(run=r, moisture=mo, method="nearest"))
                if math.isfinite(v):
                    base_session[(mo, p, int(r))] = (v, vs if math.isfinite(vs) else 0.0)
        for r in targets["run"].values:
            v = br.sel(run=r).values
            vs = brs.sel(run=r).values
            if np.all(np.isnan(v)):
                continue
            vv = v[np.isfinite(v)]
            ss = vs[np.isfinite(v)]
            base_run[(p, int(r))] = (
                float(np.mean(vv)),
                float(np.sqrt(np.nansum(ss**2)) / vv.size) if np.any(np.isfinite(ss)) else 0.0,
            )
    if not out:
        raise InputError("no valid calibration targets in the selection")
    return Problem(
        pts,
        sorted(kept),
        {m: kept[m] for m in sorted(kept)},
        out,
        base,
        base_se,
        base_run,
        base_session,
    )


# --------------------------------------------------------------------------
# runs, records and execution
# --------------------------------------------------------------------------
def _round(x: float, sig: int = 6) -> float:
    if x == 0 or not math.isfinite(x):
        return float(x)
    return float(f"{x:.{sig}g}")


def make_params(mass, ced, period, t_stall, seed=1, dt_scale=1.0, bulk_density=0.0) -> SimParams:
    """SimParams with the drive rounded to 6 significant digits (stable cache keys).

    An empty drum has no bed: its CED and bulk density are 0, so the no-sand
    runs are shared by all moisture contents."""
    return SimParams(
        mass=float(mass),
        ced=_round(float(ced)) if mass > 0 else 0.0,
        period=_round(float(period)),
        t_stall=_round(float(t_stall)),
        seed=int(seed),
        dt_scale=float(dt_scale),
        bulk_density=_round(float(bulk_density)) if mass > 0 else 0.0,
    )


@dataclass
class Record:
    key: str
    params: SimParams
    result: SimResult
    cached: bool
    stage: str
    tags: set = field(default_factory=set)  # {(moisture, mass, point)}
    retry_of: str = ""
    replicate_of: str = ""

    @property
    def ok(self) -> bool:
        return self.result.status == "ok" and math.isfinite(self.result.rpm)


class Runner:
    """Runs simulations through the cache, inline, in a thread pool or on Dask."""

    def __init__(self, sim, cache: RunCache, *, workers=1, client=None, max_runs=80):
        self.sim = sim
        self.identity = sim.identity()
        self.cache = cache
        self.workers = max(1, int(workers))
        self.client = client
        self.max_runs = max_runs
        self.records: dict[str, Record] = {}
        self.n_new = 0
        self.wall_s = 0.0

    def key(self, params: SimParams) -> str:
        return run_key(params, self.identity)

    def _call(self, params: SimParams) -> SimResult:
        return _safe_call(self.sim, params)

    def budget_left(self) -> int:
        return self.max_runs - self.n_new

    def run(self, requests: list[tuple[SimParams, set, str]], desc="simulations") -> list[Record]:
        """Run (or fetch from the cache) every request; return their records.

        A failed run is retried once with half the time step.
        """
        from .progress import progress

        out, todo = [], []
        seen = {}
        for params, tags, stage in requests:
            key = self.key(params)
            if key in seen:
                seen[key].tags |= tags
                continue
            rec = self.records.get(key)
            if rec is None:
                res = self.cache.get(key)
                if res is not None:
                    rec = Record(key, params, res, True, stage, set(tags))
                    self.records[key] = rec
            if rec is not None:
                rec.tags |= tags
                seen[key] = rec
                out.append(rec)
                if not rec.ok:
                    out.extend(self._cached_retry(rec, todo))
                continue
            rec = Record(key, params, SimResult("pending"), False, stage, set(tags))
            seen[key] = rec
            todo.append(rec)
        if not todo:
            return out
        n_allowed = max(0, self.budget_left())
        if len(todo) > n_allowed:
            log.warning(
                "run budget reached: %d of %d planned runs skipped",
                len(todo) - n_allowed,
                len(todo),
            )
            todo = todo[:n_allowed]
        bar = progress(total=len(todo), desc=desc, unit="run")
        t0 = time.perf_counter()
        try:
            for rec in self._execute(todo, bar):
                out.append(rec)
        finally:
            bar.close()
            self.wall_s += time.perf_counter() - t0
        return out

    def _cached_retry(self, rec: Record, todo: list) -> list[Record]:
        if rec.params.dt_scale <= 0.5 or rec.retry_of:
            return []
        params = replace(rec.params, dt_scale=rec.params.dt_scale * 0.5)
        key = self.key(params)
        if key in self.records:
            self.records[key].tags |= rec.tags
            return [self.records[key]]
        res = self.cache.get(key)
        new = Record(
            key,
            params,
            res if res else SimResult("pending"),
            res is not None,
            rec.stage,
            set(rec.tags),
            retry_of=rec.key,
        )
        if res is None:
            todo.append(new)
            return []
        self.records[key] = new
        return [new]

    def _finish(self, rec: Record, res: SimResult, bar) -> Record | None:
        rec.result = res
        self.cache.put(rec.key, rec.params, self.identity, res)
        self.records[rec.key] = rec
        self.n_new += 1
        bar.update(1)
        if not rec.ok:
            log.warning("run failed (%s): %s", res.reason or res.status, rec.params)
            if rec.params.dt_scale > 0.5 and not rec.retry_of:
                params = replace(rec.params, dt_scale=rec.params.dt_scale * 0.5)
                retry = Record(
                    self.key(params),
                    params,
                    SimResult("pending"),
                    False,
                    rec.stage,
                    set(rec.tags),
                    retry_of=rec.key,
                )
                bar.total += 1
                bar.refresh()
                return retry
        return None

    def _execute(self, todo: list[Record], bar):
        if self.client is None and self.workers == 1:
            queue = list(todo)
            while queue:
                rec = queue.pop(0)
                if rec.key in self.records and rec.result.status != "pending":
                    yield rec
                    continue
                res = self._call(rec.params)
                retry = self._finish(rec, res, bar)
                yield rec
                if retry is not None:
                    queue.insert(0, retry)
            return
        if self.client is not None:
            pool = self.client.get_executor(pure=False)
            own = False
        else:
            pool = ThreadPoolExecutor(max_workers=self.workers)
            own = True
        pending = {}
        try:
            for rec in todo:
                pending[pool.submit(_safe_call, self.sim, rec.params)] = rec
            while pending:
                done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                for fut in done:
                    rec = pending.pop(fut)
                    retry = self._finish(rec, fut.result(), bar)
                    yield rec
                    if retry is not None:
                        pending[pool.submit(_safe_call, self.sim, retry.params)] = retry
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
        finally:
            if own:
                pool.shutdown(wait=not pending, cancel_futures=True)


def _safe_call(sim, params: SimParams) -> SimResult:
    """Call the simulator; an exception becomes a failed result (Ctrl-C passes)."""
    try:
        res = sim(params)
    except Exception as exc:  # noqa: BLE001 - any simulator error is a failed run
        return SimResult("failed", reason=f"{type(exc).__name__}: {exc}")
    if not isinstance(res, SimResult):
        return SimResult("failed", reason=f"simulator returned {type(res).__name__}")
    if res.status == "ok" and not math.isfinite(res.rpm):
        res = replace(res, status="failed", reason=res.reason or "non-finite rpm")
    return res


# --------------------------------------------------------------------------
# the surrogate
# --------------------------------------------------------------------------
def _omega(rpm):
    return rpm * RAD_PER_RPM


class Surrogate:
    """Monotone surrogate of the sand torque, fitted to every successful run.

    ``T_s(w; m, E) = exp(a0) (m/M_REF)^a1 (1 + g E/CED_SCALE) (1 + beta w) * k[group, m]``
    with ``a1, g >= 0`` and ``beta >= BETA_MIN`` (a granular bed may resist less at
    higher speed; the bound keeps the torque balance single-valued at rig speeds);
    ``k`` is the mean ratio of the measured to the
    fitted torque over the runs of the same moisture group and mass (falling
    back to the dry runs of that mass). Stalled runs enter as one-sided
    constraints ``T_s(0) >= T_stall``. With the torque balance
    ``T_stall (1 - w/w0) - c w = T_s(w)`` the steady speed is closed-form.
    """

    def __init__(self, records: list[Record], friction: dict, t_guess: float):
        self.friction = friction  # point -> c [N m s], plus None -> global
        self.q = np.array([math.log(max(t_guess, 1e-6) * 0.5), 2.0, 1.0, 0.0])
        self.corr: dict = {}
        self.n = 0
        self._fit(records, t_guess)

    def c(self, point):
        return self.friction.get(point, self.friction.get(None, 0.0))

    @staticmethod
    def _A(q, m, ced):
        return np.exp(q[0] + q[1] * np.log(m / M_REF)) * (1.0 + q[2] * ced / CED_SCALE)

    def _fit(self, records, t_guess):
        from scipy.optimize import least_squares

        rows = []
        for r in records:
            p = r.params
            if not r.ok or p.mass <= 0:
                continue
            w = _omega(r.result.rpm)
            w0 = 2 * math.pi / p.period
            if w > 1e-6:
                t = r.result.sand_torque
                if not math.isfinite(t):
                    c = self.friction.get(None, 0.0)
                    t = p.t_stall * (1 - w / w0) - c * w
                if t <= 0:
                    continue
                rows.append((p.mass, p.ced, w, t, False, r))
            else:
                rows.append((p.mass, p.ced, 0.0, p.t_stall, True, r))
        self.n = len(rows)
        if not rows:
            return
        m = np.array([x[0] for x in rows])
        e = np.array([x[1] for x in rows])
        w = np.array([x[2] for x in rows])
        t = np.array([x[3] for x in rows])
        st = np.array([x[4] for x in rows])
        s_log = 0.03
        prior_c = np.array([math.log(t_guess * 0.5), 2.0, 1.0, 0.0])
        prior_s = np.array([5.0, 3.0, 3.0, 0.05])

        def resid(q):
            model = np.log(self._A(q, m, e) * (1 + q[3] * w))
            r = (np.log(t) - model) / s_log
            r = np.where(st, np.minimum(0.0, model - np.log(t)) / s_log, r)
            return np.concatenate([r, (q - prior_c) / prior_s])

        q0 = self.q.copy()
        if np.any(~st):
            q0[0] = float(np.log(np.median(t[~st])))
        else:
            q0[0] = float(np.log(np.max(t)) + 0.5)
        fit = least_squares(
            resid, q0, bounds=([-30, 0.0, 0.0, BETA_MIN], [30, 10.0, 100.0, 1.0]), method="trf"
        )
        self.q = fit.x
        # anchoring: log-ratio measured/fitted per (group, mass), linear in w
        acc: dict = {}
        for mm, ee, ww, tt, stalled, r in rows:
            if stalled:
                continue
            ratio = math.log(tt) - float(np.log(self._A(self.q, mm, ee) * (1 + self.q[3] * ww)))
            groups = {tag[0] for tag in r.tags if tag[1] == mm} or {None}
            for g in groups:
                acc.setdefault((g, mm), []).append((ww, ratio))
        self.corr = {}
        for k, v in acc.items():
            w_, r_ = np.array(v).T
            wm = float(np.mean(w_))
            dw = w_ - wm
            b = float(np.sum(dw * (r_ - r_.mean())) / (np.sum(dw**2) + 1.0)) if w_.size > 1 else 0.0
            self.corr[k] = (float(r_.mean()), b, wm, float(w_.min()), float(w_.max()))

    def _corr(self, group, mass):
        return self.corr.get((group, mass), self.corr.get((0.0, mass), (0.0, 0.0, 0.0, 0.0, 0.0)))

    def torque(self, group, mass, ced, w):
        """Sand torque [N m] at shaft speed *w* [rad/s]."""
        if mass <= 0:
            return 0.0
        a, b, wm, lo, hi = self._corr(group, mass)
        k = a + b * (min(max(w, lo), hi) - wm)
        return float(self._A(self.q, mass, ced)) * (1 + self.q[3] * w) * math.exp(k)

    def torque0(self, group, mass, ced):
        """Sand torque at zero speed [N m] (the stall threshold)."""
        return self.torque(group, mass, ced, 0.0)

    def rpm(self, group, mass, ced, period, t_stall, point) -> float:
        """Predicted steady rpm [1/min]: the torque balance solved by Newton steps
        on the locally linearised sand torque."""
        w0 = 2 * math.pi / period
        c = self.c(point)
        if mass <= 0:
            return t_stall / (t_stall / w0 + c) / RAD_PER_RPM
        if self.torque0(group, mass, ced) >= t_stall:
            return 0.0
        w = 0.5 * w0
        for _ in range(8):
            t0 = self.torque(group, mass, ced, w)
            h = 1e-4 * max(w, 1.0)
            t1 = (self.torque(group, mass, ced, w + h) - t0) / h
            t1 = max(t1, -0.5 * (t_stall / w0 + c))
            w_new = (t_stall - t0 + t1 * w) / (t_stall / w0 + c + t1)
            w_new = min(max(w_new, 0.0), w0)
            if abs(w_new - w) < 1e-9 * w0:
                w = w_new
                break
            w = w_new
        return max(w, 0.0) / RAD_PER_RPM


# --------------------------------------------------------------------------
# solving on the surrogate
# --------------------------------------------------------------------------
def period_for(base_rpm: float, t_stall: float, c: float) -> float:
    """Drive period [s] that gives the no-sand speed *base_rpm* [1/min].

    From ``w_b = w0 / (1 + c w0 / T_stall)``: ``period = 2 pi (1/w_b - c/T_stall)``.
    """
    wb = _omega(base_rpm)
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

    def params(self, tgt_moisture, mass, point, seed, bulk_density=0.0):
        return make_params(
            mass,
            self.ced.get(tgt_moisture, 0.0),
            self.period[point],
            self.t_stall[point],
            seed,
            bulk_density=bulk_density,
        )


def _solve(
    problem: Problem,
    S: Surrogate | None,
    y: dict,
    ybase: dict,
    sig: dict,
    settings: Settings,
    theta0: Theta | None,
    wet_open: set,
    local: bool = False,
) -> Theta:
    """Solve stages 1+2 (jointly) and 3 on the surrogate.

    *y* maps ``(moisture, mass, point)`` to target rpm, *ybase* point to the
    reference no-sand rpm, *sig* ``(moisture, mass, point)`` to the total
    standard error used as weight.
    """
    pts = problem.points
    if S is None or S.n == 0:
        t = {p: settings.t_stall_guess for p in pts}
        per = {p: period_for(ybase[p], t[p], S.c(p) if S else 0.0) for p in pts}
        return Theta(t, per, {m: 0.0 for m in problem.moistures})
    t_stall, period = {}, {}
    dry = [k for k in y if k[0] == 0.0 and k[1] > 0]
    for p in pts:
        c = S.c(p)
        keys = [k for k in dry if k[2] == p]
        lo = max(c * _omega(ybase[p]) * 1.02, 1e-6)
        tmax = max(S.torque0(0.0, k[1], 0.0) for k in keys) if keys else settings.t_stall_guess
        hi = max(lo * 10, 20.0 * tmax, 4 * settings.t_stall_guess)

        def obj(x, p=p, c=c, keys=keys):
            t = math.exp(x)
            per = period_for(ybase[p], t, c)
            return sum(((S.rpm(0.0, k[1], 0.0, per, t, p) - y[k]) / sig[k]) ** 2 for k in keys)

        if local and theta0 is not None:
            x0 = math.log(theta0.t_stall[p])
            x = _minimize_1d(obj, max(x0 - 0.15, math.log(lo)), x0 + 0.15, n_scan=7)
        elif keys:
            x = _minimize_1d(obj, math.log(lo), math.log(hi))
        else:
            x = math.log(settings.t_stall_guess)
        t_stall[p] = math.exp(x)
        period[p] = period_for(ybase[p], t_stall[p], c)
    ced = {0.0: 0.0}
    xmax = math.log1p(settings.ced_max / 100.0)
    for mo in problem.moistures:
        if mo == 0.0:
            continue
        keys = [k for k in y if k[0] == mo and k[1] > 0]
        if not keys:
            ced[mo] = 0.0
            continue

        def obj(x, mo=mo, keys=keys):
            e = 100.0 * math.expm1(x)
            return sum(
                ((S.rpm(mo, k[1], e, period[k[2]], t_stall[k[2]], k[2]) - y[k]) / sig[k]) ** 2
                for k in keys
            )

        if local and theta0 is not None:
            x0 = math.log1p(theta0.ced[mo] / 100.0)
            x = _minimize_1d(obj, max(x0 - 0.3, 0.0), min(x0 + 0.3, xmax), n_scan=7)
        else:
            x = _minimize_1d(obj, 0.0, xmax)
        ced[mo] = 100.0 * math.expm1(x)
    return Theta(t_stall, period, ced)


# --------------------------------------------------------------------------
# the calibration
# --------------------------------------------------------------------------
def _friction(records: list[Record], problem: Problem) -> dict:
    """Bearing friction ``c`` [N m s]: per point from the latest no-sand run
    there (``c = T_stall (1/w - 1/w0)``), globally from the runs' friction torque."""
    vals = []
    per_point = {}
    for r in records:
        if not r.ok:
            continue
        w = _omega(r.result.rpm)
        if w > 1e-3 and math.isfinite(r.result.friction_torque):
            vals.append(r.result.friction_torque / w)
        if r.params.mass == 0 and w > 1e-3:
            w0 = 2 * math.pi / r.params.period
            c = r.params.t_stall * (1 / w - 1 / w0)
            for tag in r.tags:
                per_point[tag[2]] = max(c, 0.0)
    out = dict(per_point)
    if vals:
        out[None] = float(np.median(vals))
    elif per_point:
        out[None] = float(np.median(list(per_point.values())))
    return out


def _noise(records: list[Record], settings: Settings) -> float:
    """DEM noise of one run's rpm [1/min]: the larger of the runs' own standard
    errors and the seed-replicate scatter."""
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
    if reps:
        s = max(s, math.sqrt(float(np.mean(reps))))
    return max(s, settings.min_noise_rpm)


@dataclass
class _State:
    problem: Problem
    settings: Settings
    runner: Runner
    active: set = field(default_factory=set)  # target keys (moisture, mass, point)
    wet_open: set = field(default_factory=set)
    theta: Theta | None = None
    S: Surrogate | None = None
    sigma: float = 0.0
    rounds: int = 0

    def records(self):
        """All runs in a canonical order (by cache key), so the surrogate and the
        solve do not depend on the order in which parallel runs finished; a rerun
        from the cache then retraces the same path and repeats nothing."""
        return [self.runner.records[k] for k in sorted(self.runner.records)]

    def refresh(self):
        recs = self.records()
        fr = _friction(recs, self.problem)
        self.S = Surrogate(recs, fr, self.settings.t_stall_guess) if recs else None
        self.sigma = _noise(recs, self.settings)
        y, ybase, sig = self.weights()
        self.theta = _solve(
            self.problem, self.S, y, ybase, sig, self.settings, self.theta, self.wet_open
        )

    def weights(self):
        y = {
            (t.moisture, t.mass, t.point): t.rpm
            for t in self.problem.targets
            if t.moisture == 0.0 or t.moisture in self.wet_open
        }
        sig = {
            (t.moisture, t.mass, t.point): math.hypot(t.se, self.sigma)
            for t in self.problem.targets
        }
        return y, dict(self.problem.base), sig

    def predict(self, key, params: SimParams) -> float:
        mo, m, p = key
        return self.S.rpm(mo, m, params.ced, params.period, params.t_stall, p)

    def best_record(self, key):
        """The successful run at *key* closest (by the surrogate) to the current
        parameters, its predicted drift [1/min], or (None, inf)."""
        target = self.theta.params(
            key[0], key[1], key[2], self.settings.seed, self.settings.bulk_for(key[0])
        )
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

    def failed_at(self, key, params):
        k = self.runner.key(params)
        r = self.runner.records.get(k)
        if r is None or r.ok:
            return False
        retry = self.runner.key(replace(params, dt_scale=params.dt_scale * 0.5))
        rr = self.runner.records.get(retry)
        return rr is not None and not rr.ok

    def needed(self, only_missing=False):
        tol = self.settings.tol_sigma * self.sigma
        reqs = []
        for key in sorted(self.active):
            rec, drift = self.best_record(key)
            params = self.theta.params(
                key[0], key[1], key[2], self.settings.seed, self.settings.bulk_for(key[0])
            )
            if self.failed_at(key, params):
                continue
            if rec is None or (not only_missing and drift > tol):
                log.debug("needs a run: %s (drift %.1f > tol %.1f rpm)", key, drift, tol)
                reqs.append((params, {key}, "verify" if rec else "explore"))
        return reqs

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
            if not merged or self.runner.budget_left() <= 0:
                return
            log.info("%s: %d simulations", phase, len(merged))
            self.runner.run(list(merged.values()), desc=phase)
            self.rounds += 1
            if only_missing:
                self.refresh()
                return


def _plan_phases(problem: Problem):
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
        Selection (see :func:`select_targets`); default: the report's 36 points.
    cache : RunCache or path, optional
        Run cache (``processed/cache/runs``); default in memory.
    workers : int
        Simulations run side by side (threads; each LAMMPS run is a subprocess).
    client : distributed.Client, optional
        Submit the simulations to this Dask cluster instead.
    settings : Settings, optional

    Returns
    -------
    xarray.Dataset
        See :func:`assemble` for the variables.
    """
    settings = settings or Settings()
    if not isinstance(cache, RunCache):
        cache = RunCache(cache)
    problem = select_targets(targets, points, moistures, masses, min_se=settings.min_target_se)
    runner = Runner(sim, cache, workers=workers, client=client, max_runs=settings.max_runs)
    st = _State(problem, settings, runner)
    t0 = time.perf_counter()
    for i, (name, keys, explore, wet) in enumerate(_plan_phases(problem)):
        st.active |= set(keys)
        if wet is not None:
            st.wet_open.add(wet)
        st.converge(
            name,
            only_missing=explore is True,
            max_rounds=explore if explore is not True and explore else None,
        )
        if i == 0 and settings.replicates > 0:
            _replicates(st)
    st.converge("final check")
    st.refresh()
    log.info(
        "calibration used %d new simulations (%d from the cache)",
        runner.n_new,
        sum(r.cached for r in runner.records.values()),
    )
    return assemble(st, time.perf_counter() - t0, targets)


def _replicates(st: _State):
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


# --------------------------------------------------------------------------
# uncertainties and mappings
# --------------------------------------------------------------------------
def _uncertainty(st: _State):
    """Standard errors of T_stall(p), period(p), CED(moisture) by linear error
    propagation of every target's error (target se and DEM noise) through the
    whole solve, scaled by sqrt(max(1, reduced chi^2)) of each stage."""
    y, ybase, sig = st.weights()
    theta = _solve(st.problem, st.S, y, ybase, sig, st.settings, st.theta, st.wet_open)
    names = [("t_stall", p) for p in st.problem.points] + [("period", p) for p in st.problem.points]
    names += [("ced", m) for m in st.problem.moistures]

    def vec(th):
        return np.array([getattr(th, n)[k] for n, k in names])

    def solved(yy, bb):
        return vec(_solve(st.problem, st.S, yy, bb, sig, st.settings, theta, st.wet_open, True))

    def shifted(d, key, h):
        out = dict(d)
        out[key] += h
        return out

    v0 = vec(theta)
    var = np.zeros(v0.size)
    # central differences of the solution w.r.t. each target and each baseline,
    # weighted by that input's standard error
    for key in list(y):
        h = 0.25 * sig[key]
        d = (solved(shifted(y, key, h), ybase) - solved(shifted(y, key, -h), ybase)) / (2 * h)
        var += (d * sig[key]) ** 2
    for p in st.problem.points:
        h = 0.25 * max(st.problem.base_se[p], 1e-3)
        d = (solved(y, shifted(ybase, p, h)) - solved(y, shifted(ybase, p, -h))) / (2 * h)
        var += (d * st.problem.base_se[p]) ** 2
    se = np.sqrt(var)
    # chi^2 per stage on the surrogate at the solution
    chi = {}
    dry = [k for k in y if k[0] == 0.0 and k[1] > 0]
    chi["dry"] = _chi2(st, theta, dry, y, sig, n_par=len(st.problem.points))
    for m in st.problem.moistures:
        if m > 0:
            keys = [k for k in y if k[0] == m and k[1] > 0]
            chi[m] = _chi2(st, theta, keys, y, sig, n_par=1)
    out = {}
    for (n, k), s in zip(names, se, strict=True):
        scale = math.sqrt(max(1.0, chi["dry"] if n != "ced" else chi.get(k, 1.0)))
        if n == "ced" and k == 0.0:
            s = 0.0
        out[(n, k)] = float(s * scale)
    return theta, out, chi


def _chi2(st, theta, keys, y, sig, n_par):
    if not keys:
        return 1.0
    r = [
        (
            (
                st.S.rpm(
                    k[0],
                    k[1],
                    theta.ced.get(k[0], 0.0),
                    theta.period[k[2]],
                    theta.t_stall[k[2]],
                    k[2],
                )
                - y[k]
            )
            / sig[k]
        )
        ** 2
        for k in keys
    ]
    dof = max(len(keys) - n_par, 1)
    return float(sum(r) / dof)


MAPPINGS = {
    "linear": ("a + b*x", lambda x, a, b: a + b * x, 2),
    "reciprocal": ("a + b/x", lambda x, a, b: a + b / x, 2),
    "exponential": ("a*exp(-x/b) + c", lambda x, a, b, c: a * np.exp(-x / b) + c, 3),
    "proportional": ("b*x", lambda x, b: b * x, 1),
}


def fit_mapping(x, y, se, models):
    """Weighted least-squares fits of ``y(x)`` for each model name.

    Returns a dict name -> (coef, coef_se, chi2, aic) or None where the model has
    as many parameters as points (AIC = chi2 + 2k).
    """
    import warnings

    from scipy.optimize import OptimizeWarning, curve_fit

    x = np.asarray(x, float)
    y = np.asarray(y, float)
    se = np.maximum(np.asarray(se, float), 1e-12)
    out = {}
    for name in models:
        _, f, k = MAPPINGS[name]
        if x.size <= k:
            out[name] = None
            continue
        if name == "linear":
            p0 = np.polyfit(x, y, 1)[::-1]
        elif name == "reciprocal":
            p0 = np.polyfit(1 / x, y, 1)[::-1]
        elif name == "exponential":
            p0 = [y[0] - y[-1], (x[-1] - x[0]) / 2, y[-1]]
        else:
            p0 = [float(np.sum(x * y) / np.sum(x * x))]
        try:
            with warnings.catch_warnings():
                # a degenerate fit returns an infinite covariance; reported as NaN below
                warnings.simplefilter("ignore", OptimizeWarning)
                coef, cov = curve_fit(f, x, y, p0=p0, sigma=se, absolute_sigma=True, maxfev=20000)
        except (RuntimeError, ValueError):
            out[name] = None
            continue
        cov = np.where(np.isfinite(cov), cov, np.nan)
        chi2 = float(np.sum(((f(x, *coef) - y) / se) ** 2))
        out[name] = (coef, np.sqrt(np.diag(cov)), chi2, chi2 + 2 * k)
    return out


# --------------------------------------------------------------------------
# the result Dataset
# --------------------------------------------------------------------------
def _var(dims, data, units, long_name, **attrs):
    a = {"long_name": long_name, **attrs}
    if units:
        a["units"] = units
    return (dims, data, a)


def assemble(st: _State, wall_s: float, targets):
    """Build the calibration Dataset from the final state."""
    import xarray as xr

    pr = st.problem
    theta, se, chi = _uncertainty(st)
    at_bound = []
    for m, e in theta.ced.items():
        if m > 0 and e >= 0.99 * st.settings.ced_max:
            log.warning(
                "CED at %g %% is at the search bound (%g J/m^3): the model cannot slow "
                "the sand enough; its standard error is undefined",
                m,
                st.settings.ced_max,
            )
            se[("ced", m)] = float("nan")
            at_bound.append(f"ced {m:g} %")
        elif m > 0 and e <= 1e-3 * st.settings.ced_max:
            log.warning(
                "CED at %g %% is at the lower search bound (%g J/m^3): no cohesion "
                "improves the fit (the model's response to CED is flat or jumps, e.g. "
                "between stalling and clearing the sand); its standard error is undefined",
                m,
                e,
            )
            se[("ced", m)] = float("nan")
            at_bound.append(f"ced {m:g} % (lower bound)")
    for (name, key), v in list(se.items()):
        fixed = name == "ced" and key == 0.0  # CED = 0 for dry sand by definition
        if not fixed and np.isfinite(v) and v <= 0.0:
            # the solution did not move under any perturbation of the targets: the
            # model's response is flat or jumps (e.g. stall vs clearing) near it
            log.warning(
                "%s at %g: the model's response is flat or discontinuous there, so its "
                "standard error is undefined (reported as NaN)",
                name,
                key,
            )
            se[(name, key)] = float("nan")
            at_bound.append(f"{name} {key:g} (undefined error)")
    pts = np.array(pr.points)
    moist = np.array(pr.moistures)
    masses = np.array(sorted({m for ms in pr.masses.values() for m in ms}))
    runs = sorted({r for (_, r) in pr.base_run})
    c_pt = np.array([st.S.c(p) if st.S else np.nan for p in pts])

    # --- model vs experiment table
    shape = (moist.size, masses.size, pts.size)
    exp_rpm = np.full(shape, np.nan)
    exp_se = np.full(shape, np.nan)
    mod_rpm = np.full(shape, np.nan)
    mod_se = np.full(shape, np.nan)
    drift = np.full(shape, np.nan)
    used = np.full(shape, "", dtype=object)
    for t in pr.targets:
        i, j, k = (
            int(np.where(moist == t.moisture)[0][0]),
            int(np.where(masses == t.mass)[0][0]),
            int(np.where(pts == t.point)[0][0]),
        )
        exp_rpm[i, j, k] = t.rpm
        exp_se[i, j, k] = t.se
        key = (t.moisture, t.mass, t.point)
        rec, d = st.best_record(key) if key in st.active else (None, math.inf)
        if rec is not None:
            mod_rpm[i, j, k] = rec.result.rpm
            mod_se[i, j, k] = rec.result.rpm_se
            drift[i, j, k] = d
            used[i, j, k] = rec.key
    diff = mod_rpm - exp_rpm
    fin = np.isfinite(diff)
    rms = float(np.sqrt(np.mean(diff[fin] ** 2))) if fin.any() else float("nan")
    mx = float(np.max(np.abs(diff[fin]))) if fin.any() else float("nan")

    # --- per-run stage 1
    per_run = np.full((pts.size, len(runs)), np.nan)
    per_run_se = np.full((pts.size, len(runs)), np.nan)
    for k, p in enumerate(pts):
        t = theta.t_stall[p]
        ts = se[("t_stall", p)]
        c = st.S.c(p) if st.S else 0.0
        for j, r in enumerate(runs):
            if (p, r) not in pr.base_run:
                continue
            b, bs = pr.base_run[(p, r)]
            per_run[k, j] = period_for(b, t, c)
            wb = _omega(b)
            d_wb = 2 * math.pi / wb**2 * RAD_PER_RPM  # |d period / d rpm|
            d_t = 2 * math.pi * c / t**2
            per_run_se[k, j] = math.hypot(d_wb * bs, d_t * ts)

    # --- each session's (moisture, run) own baseline
    per_ses = np.full((moist.size, pts.size, len(runs)), np.nan)
    per_ses_se = np.full_like(per_ses, np.nan)
    for (mo, p, r), (b, bs) in pr.base_session.items():
        if r not in runs or b <= 0:
            continue
        i, k, j = int(np.where(moist == mo)[0][0]), int(np.where(pts == p)[0][0]), runs.index(r)
        t, ts = theta.t_stall[p], se[("t_stall", p)]
        c = st.S.c(p) if st.S else 0.0
        per_ses[i, k, j] = period_for(b, t, c)
        per_ses_se[i, k, j] = math.hypot(
            2 * math.pi / _omega(b) ** 2 * RAD_PER_RPM * bs, 2 * math.pi * c / t**2 * ts
        )
    flat = per_ses.transpose(1, 0, 2).reshape(pts.size, -1)
    ses_spread = np.full(pts.size, np.nan)
    for k in range(pts.size):
        v = flat[k][np.isfinite(flat[k])]
        if v.size > 1:
            ses_spread[k] = float(np.std(v, ddof=1))

    # --- simulations
    recs = sorted(
        st.runner.records.values(),
        key=lambda r: (r.stage, r.params.mass, r.params.ced, r.params.period, r.params.seed),
    )
    sim_vars = {
        "sim_key": _var(
            ("sim",),
            np.array([r.key for r in recs], dtype=object),
            "",
            "cache key (sha256 of inputs and simulator identity)",
        ),
        "sim_mass": _var(("sim",), np.array([r.params.mass for r in recs]), "kg", "added mass"),
        "sim_ced": _var(
            ("sim",), np.array([r.params.ced for r in recs]), "J/m^3", "cohesion energy density"
        ),
        "sim_period": _var(
            ("sim",), np.array([r.params.period for r in recs]), "s", "drive period"
        ),
        "sim_t_stall": _var(
            ("sim",), np.array([r.params.t_stall for r in recs]), "N m", "stall torque"
        ),
        "sim_seed": _var(("sim",), np.array([r.params.seed for r in recs]), "1", "bed seed"),
        "sim_bulk_density": _var(
            ("sim",),
            np.array([r.params.bulk_density for r in recs]),
            "kg m-3",
            "bulk density of the bed (0: the simulator's default)",
        ),
        "sim_dt_scale": _var(
            ("sim",), np.array([r.params.dt_scale for r in recs]), "1", "time-step multiplier"
        ),
        "sim_rpm": _var(
            ("sim",), np.array([r.result.rpm for r in recs], float), "1/min", "steady rpm"
        ),
        "sim_rpm_se": _var(
            ("sim",),
            np.array([r.result.rpm_se for r in recs], float),
            "1/min",
            "standard error of the steady rpm",
        ),
        "sim_sand_torque": _var(
            ("sim",),
            np.array([r.result.sand_torque for r in recs], float),
            "N m",
            "mean resistance torque of the sand on the impeller",
        ),
        "sim_steady": _var(
            ("sim",),
            np.array([int(bool(r.result.steady)) for r in recs]),
            "1",
            "1 where a steady state was reached",
        ),
        "sim_status": _var(
            ("sim",), np.array([r.result.status for r in recs], dtype=object), "", "ok or failed"
        ),
        "sim_reason": _var(
            ("sim",),
            np.array([r.result.reason or "" for r in recs], dtype=object),
            "",
            "why the run failed",
        ),
        "sim_stage": _var(
            ("sim",),
            np.array([r.stage for r in recs], dtype=object),
            "",
            "calibration phase that requested the run",
        ),
        "sim_cached": _var(
            ("sim",),
            np.array([int(r.cached) for r in recs]),
            "1",
            "1 where the result came from the run cache",
        ),
        "sim_retry_of": _var(
            ("sim",),
            np.array([r.retry_of for r in recs], dtype=object),
            "",
            "key of the failed run this one retries",
        ),
    }
    fits = {}
    for name, x, yv, ys, models in (
        (
            "period",
            pts,
            [theta.period[p] for p in pts],
            [se[("period", p)] for p in pts],
            ("linear", "reciprocal", "exponential"),
        ),
        (
            "t_stall",
            pts,
            [theta.t_stall[p] for p in pts],
            [se[("t_stall", p)] for p in pts],
            ("linear",),
        ),
        (
            "ced",
            moist[moist > 0],
            [theta.ced[m] for m in moist if m > 0],
            [se[("ced", m)] for m in moist if m > 0],
            ("proportional", "linear"),
        ),
    ):
        fits[name] = (fit_mapping(x, yv, ys, models), models)

    data = {
        "period": _var(
            ("point",),
            np.array([theta.period[p] for p in pts]),
            "s",
            "drive period of rotation (pooled baseline)",
        ),
        "period_se": _var(
            ("point",), np.array([se[("period", p)] for p in pts]), "s", "standard error of period"
        ),
        "t_stall": _var(
            ("point",), np.array([theta.t_stall[p] for p in pts]), "N m", "motor stall torque"
        ),
        "t_stall_se": _var(
            ("point",),
            np.array([se[("t_stall", p)] for p in pts]),
            "N m",
            "standard error of t_stall",
        ),
        "friction_coefficient": _var(
            ("point",), c_pt, "N m s", "bearing friction coefficient c (friction torque c*omega)"
        ),
        "ced": _var(
            ("moisture",),
            np.array([theta.ced[m] for m in moist]),
            "J/m^3",
            "cohesion energy density (SJKR)",
        ),
        "ced_se": _var(
            ("moisture",),
            np.array([se[("ced", m)] for m in moist]),
            "J/m^3",
            "standard error of ced",
        ),
        "period_run": _var(
            ("point", "run"),
            per_run,
            "s",
            "drive period from run r's baseline (mean over the moistures' sessions of run r)",
        ),
        "period_run_se": _var(("point", "run"), per_run_se, "s", "standard error of period_run"),
        "period_run_spread": _var(
            ("point",),
            np.nanstd(per_run, axis=1, ddof=1) if len(runs) > 1 else np.full(pts.size, np.nan),
            "s",
            "standard deviation of period_run over runs",
        ),
        "period_session": _var(
            ("moisture", "point", "run"),
            per_ses,
            "s",
            "drive period from each session's (moisture, run) own no-sand baseline",
        ),
        "period_session_se": _var(
            ("moisture", "point", "run"), per_ses_se, "s", "standard error of period_session"
        ),
        "period_session_spread": _var(
            ("point",), ses_spread, "s", "standard deviation of period_session over sessions"
        ),
        "baseline_ref_rpm": _var(
            ("point",), np.array([pr.base[p] for p in pts]), "1/min", "pooled no-sand target rpm"
        ),
        "experiment_rpm": _var(
            ("moisture", "mass", "point"),
            exp_rpm,
            "1/min",
            "baseline-corrected experimental rpm (trendline, pooled over runs)",
        ),
        "experiment_rpm_se": _var(
            ("moisture", "mass", "point"), exp_se, "1/min", "standard error of experiment_rpm"
        ),
        "model_rpm": _var(
            ("moisture", "mass", "point"),
            mod_rpm,
            "1/min",
            "simulated steady rpm at the calibrated parameters",
        ),
        "model_rpm_se": _var(
            ("moisture", "mass", "point"), mod_se, "1/min", "standard error of model_rpm"
        ),
        "difference": _var(("moisture", "mass", "point"), diff, "1/min", "model minus experiment"),
        "model_drift": _var(
            ("moisture", "mass", "point"),
            drift,
            "1/min",
            "surrogate-estimated change of model_rpm from the simulated to the final parameters",
        ),
        "model_sim_key": _var(
            ("moisture", "mass", "point"), used, "", "cache key of the simulation behind model_rpm"
        ),
        "report_period": _var(
            ("point",),
            np.array([REPORT["period"].get(float(p), np.nan) for p in pts]),
            "s",
            "period of rotation used in the report (fix move, LIGGGHTS)",
        ),
        "report_ced": _var(
            ("moisture",),
            np.array([REPORT["ced"].get(float(m), np.nan) for m in moist]),
            "J/m^3",
            "CED used in the report",
        ),
        **sim_vars,
    }
    coef = ["a", "b", "c"]
    for name, (res, models) in fits.items():
        cf = np.full((len(models), 3), np.nan)
        cs = np.full((len(models), 3), np.nan)
        aic = np.full(len(models), np.nan)
        for i, mname in enumerate(models):
            r = res[mname]
            if r is None:
                continue
            vals, errs, _, a = r
            off = 1 if mname == "proportional" else 0
            cf[i, off : off + len(vals)] = vals
            cs[i, off : off + len(vals)] = errs
            aic[i] = a
        dim = f"{name}_model"
        data[f"{name}_fit_coef"] = _var(
            (dim, "coef"), cf, "", f"coefficients of the {name} mapping"
        )
        data[f"{name}_fit_coef_se"] = _var(
            (dim, "coef"), cs, "", f"standard errors of {name}_fit_coef"
        )
        data[f"{name}_fit_aic"] = _var((dim,), aic, "1", f"AIC (chi2 + 2k) of the {name} mapping")
        data[f"{name}_fit_formula"] = _var(
            (dim,),
            np.array([MAPPINGS[m][0] for m in models], dtype=object),
            "",
            "formula (x: pressure [kPa] or moisture [percent])",
        )
    failed = [
        {
            "key": r.key,
            "params": r.params.as_dict(),
            "reason": r.result.reason,
            "retried": any(o.retry_of == r.key for o in recs),
        }
        for r in recs
        if not r.ok
    ]
    coords = {
        "point": _var(("point",), pts, "kPa", "calibration pressure point"),
        "moisture": _var(("moisture",), moist, "percent", "moisture content, wet basis"),
        "mass": _var(("mass",), masses, "kg", "added mass of sand in the drum"),
        "run": _var(
            ("run",),
            np.array(runs, dtype=int),
            "1",
            "run (repeat of the whole experiment, one day)",
        ),
        "sim": _var(("sim",), np.arange(len(recs)), "1", "simulation index"),
        "coef": ("coef", coef),
    }
    for name, (_, models) in fits.items():
        coords[f"{name}_model"] = (f"{name}_model", list(models))
    ds = xr.Dataset(data, coords=coords)
    best = {}
    for name, (res, _models) in fits.items():
        cands = [(r[3], m) for m, r in res.items() if r is not None]
        best[name] = min(cands)[1] if cands else ""
    ds.attrs.update(
        {
            "title": "sandcal calibration",
            "rms_difference": rms,
            "max_abs_difference": mx,
            "n_points": int(fin.sum()),
            "n_simulations_new": int(st.runner.n_new),
            "n_simulations_cached": int(sum(r.cached for r in recs)),
            "n_simulations_used": len(recs),
            "n_failed": len(failed),
            "at_search_bound": json.dumps(at_bound),
            "failed_runs": json.dumps(failed),
            "dem_noise_rpm": float(st.sigma),
            "tolerance_rpm": float(st.settings.tol_sigma * st.sigma),
            "chi2_reduced": json.dumps({str(k): v for k, v in chi.items()}),
            "best_mapping": json.dumps(best),
            "simulation_wall_s": float(st.runner.wall_s),
            "calibration_wall_s": float(wall_s),
            "simulator_identity": json.dumps(st.runner.identity, default=str),
            "stage_coupling": "stages 1 and 2 solved jointly: period eliminated analytically "
            "for each trial T_stall; bearing friction refreshed by fixed-point "
            "iteration from the no-sand runs",
            "report_rms_difference": REPORT["rms"],
            "report_max_abs_difference": REPORT["max"],
            "settings": json.dumps(st.settings.__dict__),
        }
    )
    return ds


# --------------------------------------------------------------------------
# dry run
# --------------------------------------------------------------------------
def plan(
    targets,
    sim,
    *,
    points=None,
    moistures=None,
    masses=None,
    cache=None,
    settings: Settings | None = None,
):
    """The simulations a calibration would start with, and an estimate of the rest.

    Returns a list of dicts (phase, params, cached, cost_s) for the first
    phase, whose inputs are known before any run, and for the later phases one
    row per target point at the starting drive (their drive is decided by the
    earlier runs, so these are estimates of count and cost).
    """
    settings = settings or Settings()
    if not isinstance(cache, RunCache):
        cache = RunCache(cache)
    problem = select_targets(targets, points, moistures, masses, min_se=settings.min_target_se)
    ident = sim.identity()
    theta = _solve(problem, None, {}, problem.base, {}, settings, None, set())
    rows = []
    seen = set()
    for name, keys, _explore, _wet in _plan_phases(problem):
        for key in keys:
            ident_key = (0.0 if key[1] == 0 else key[0], key[1], key[2])
            if ident_key in seen:  # a later phase re-runs a point only if it drifted
                continue
            seen.add(ident_key)
            ced = 0.0 if key[0] == 0 else 5000.0
            prm = make_params(
                key[1],
                ced,
                theta.period[key[2]],
                theta.t_stall[key[2]],
                settings.seed,
                bulk_density=settings.bulk_for(key[0]),
            )
            exact = name.startswith("stage 2 explore")
            rows.append(
                {
                    "phase": name,
                    "moisture": key[0],
                    "mass": key[1],
                    "point": key[2],
                    "params": prm,
                    "exact": exact,
                    "cached": exact and run_key(prm, ident) in cache,
                    "cost_s": float(sim.estimate_cost(prm)),
                }
            )
    return rows
