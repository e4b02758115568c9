"""Multi-fidelity calibration: a fine preset (``r3mm``) that starts from a
finished coarse calibration (``fast``) and only corrects its surrogate.

A fine run costs 10-50 times a coarse one, so the fine model is not searched
from scratch. The coarse calibration gives the parameters ``theta_c`` and a
surrogate ``T_c`` of the coarse sand torque. The fine model is taken to differ
from the coarse one by a factor per moisture and mass (the bed's grain size
changes how deep the paddle digs in and how hard the bed resists, at every
drive alike)::

    T_f(w; m, E, rho) = T_c(w; m, E, rho) * exp(r[moisture, m])

One fine run per moisture and mass, at the middle pressure point and at
``theta_c``, measures ``r``: the log-ratio of its sand torque to ``T_c`` at its
own speed. A stalled fine run gives a lower bound (its sand torque at rest is
at least the stall torque). The three stages are then solved again on the
corrected surrogate, and a fine point is run again only where the new
parameters move it by more than the DEM noise tolerance, within a budget of
fine runs (``Settings.max_runs`` of the fine runner).

The DEM noise (the weights, the tolerance, the errors) is the larger of the fine
runs' own and the coarse calibration's: the fine preset's bed-to-bed scatter is
not measured, and most model values come from the coarse surrogate's shape.

The model column of the result is the fine run at the points that have one and
the corrected surrogate at the others (``model_sim_key`` = ``"surrogate"``); the
summary says how many of each. The coarse runs are not repeated: they come from
the run cache of the coarse calibration.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..seam import SimParams, SimResult
from . import spec
from .result import assemble
from .runner import Record, RunCache, Runner
from .search import State, dem_noise
from .settings import Settings, is_stalled, omega
from .surrogate import Surrogate, stalled_runs

log = logging.getLogger(__name__)

#: Smallest sand torque [N m] a fine run's log-ratio is taken of: a paddle that
#: clears the bed reads about 0, and below this the rpm is the no-load rpm anyway.
TORQUE_FLOOR = 1.0e-4


def log_ratio(rec: Record, coarse: Surrogate, group) -> tuple[float, bool]:
    """The log-ratio ``log(T_fine / T_coarse)`` of one fine run, and whether it
    is only a lower bound (a stalled run: its sand torque at rest is at least
    the stall torque)."""
    p = rec.params
    w = omega(rec.result.rpm)
    if is_stalled(rec.result.rpm):
        t_c = coarse.torque0(group, p.mass, p.ced, p.bulk_density)
        return math.log(p.t_stall / max(t_c, 1e-300)), True
    t_f = rec.result.sand_torque
    if not math.isfinite(t_f):  # from the torque balance
        w0 = 2 * math.pi / p.period
        t_f = p.t_stall * (1 - w / w0) - coarse.c(None) * w
    t_c = coarse.torque(group, p.mass, p.ced, w, p.bulk_density)
    return math.log(max(t_f, TORQUE_FLOOR) / max(t_c, 1e-300)), False


def ratios(records: list[Record], coarse: Surrogate) -> dict:
    """``r[(moisture, mass)]``: the mean log-ratio of the free fine runs there,
    raised to the largest lower bound of the stalled ones."""
    free: dict = {}
    bound: dict = {}
    for r in records:
        if not r.ok or r.params.mass <= 0:
            continue
        for mo, m, _p in r.tags:
            if m != r.params.mass:
                continue
            v, lower = log_ratio(r, coarse, mo)
            (bound if lower else free).setdefault((mo, m), []).append(v)
    out = {}
    for k in set(free) | set(bound):
        v = float(np.mean(free[k])) if k in free else -math.inf
        out[k] = max(v, max(bound.get(k, [-math.inf])))
    return out


class Corrected(Surrogate):
    """The coarse surrogate times ``exp(r[moisture, mass])`` (see the module
    notes); a moisture and mass without a fine run keep the coarse torque."""

    def __init__(self, coarse: Surrogate, fine_records: list[Record]):  # no fit of its own
        self.coarse = coarse
        self.friction = coarse.friction  # c(point), used by rpm()
        self.n = coarse.n
        self.ratio = ratios(fine_records, coarse)
        self.stalls = stalled_runs(fine_records)  # a coarse stall says nothing of the fine bed
        self.breakaway = 1.0

    def torque(self, group, mass, ced, w, bulk=0.0):
        t = self.coarse.torque(group, mass, ced, w, bulk)
        return t * math.exp(self.ratio.get((group, mass), 0.0))


@dataclass
class FineState(State):
    """The search state of the fine preset: its records are the fine runs, its
    surrogate the corrected coarse one, and a point without a fine run is
    reported from that surrogate."""

    coarse: Surrogate | None = None
    coarse_sigma: float = 0.0
    predict_missing: bool = True

    def fit(self, recs):
        """The corrected coarse surrogate, and the larger of the fine runs' noise
        and the coarse one (most model values come from the coarse surrogate's shape)."""
        ok = [r for r in recs if r.ok and r.params.mass > 0]
        fine = dem_noise(recs, self.settings) if ok else 0.0
        return Corrected(self.coarse, recs), max(fine, self.coarse_sigma)

    def needed(self, only_missing=False):
        """As :meth:`State.needed`, the points without a fine run first, then
        by decreasing drift: when the fine-run budget is short, it goes to the
        points the new parameters moved most."""
        reqs = super().needed(only_missing)

        def drift(req):
            (key,) = req[1]
            return self.best_record(key)[1]

        return sorted(reqs, key=lambda r: -drift(r))


def correction_points(problem) -> list[tuple]:
    """One fine point per moisture and mass with sand: at the middle pressure."""
    pts = problem.points
    mid = pts[len(pts) // 2]
    groups = sorted({(t.moisture, t.mass) for t in problem.targets if t.mass > 0})
    return [(mo, m, mid) for mo, m in groups]


def multifidelity(
    coarse: State,
    sim: Callable[[SimParams], SimResult],
    *,
    cache: RunCache | str | None = None,
    workers: int = 1,
    client=None,
    settings: Settings | None = None,
    study=None,
    coarse_wall_s: float = 0.0,
):
    """Calibrate the fine simulator *sim* from the finished coarse search *coarse*
    (:func:`sandcal.calibrate.calibration.search`).

    The first round runs one fine point per moisture and mass at the coarse
    parameters (:func:`correction_points`); then the stages are solved on the
    corrected surrogate and drifted points are run again, until none drifts or
    ``settings.max_runs`` fine runs are spent. Returns the calibration Dataset
    (as :func:`sandcal.calibrate.calibrate`), with the multi-fidelity attributes
    ``fidelity``, ``coarse_*`` and ``fine_log_ratio``.
    """
    settings = settings or coarse.settings
    if not isinstance(cache, RunCache):
        cache = RunCache(cache)
    runner = Runner(sim, cache, workers=workers, client=client, max_runs=settings.max_runs)
    st = FineState(
        coarse.problem,
        settings,
        runner,
        coarse=coarse.S,
        coarse_sigma=coarse.sigma,
    )
    st.wet_open = set(coarse.wet_open)
    keys = correction_points(coarse.problem)
    st.active = set(keys)
    st.theta = coarse.theta  # the first fine round runs at the coarse answer
    st.sigma = coarse.sigma
    t0 = time.perf_counter()
    reqs = [(p, tags, f"fine correction:{kind}") for p, tags, kind in st.needed()]
    if reqs:
        log.info("multi-fidelity: %d fine runs at the coarse parameters", len(reqs))
        runner.run(reqs, desc="fine runs (correction)")
    st.converge("fine check")
    st.refresh()
    ds = assemble(st, time.perf_counter() - t0 + coarse_wall_s, study)
    ds.attrs.update(_attrs(coarse, st, ds))
    return ds


def _attrs(coarse: State, st: FineState, ds) -> dict:
    pr = coarse.problem
    mod = ds["model_sim_key"].values
    n_sur = int(np.sum(mod == spec.SURROGATE_KEY))
    c_ident = coarse.runner.identity
    return {
        "fidelity": (
            f"multi-fidelity: fine runs of {st.runner.identity.get('preset', '?')} correct the "
            f"surrogate of a {c_ident.get('preset', '?')} calibration by a factor per moisture "
            "and mass; model values without a fine run come from the corrected surrogate"
        ),
        "n_model_from_surrogate": n_sur,
        "coarse_preset": str(c_ident.get("preset", "")),
        "coarse_n_simulations": len(coarse.runner.records),
        "coarse_dem_noise_rpm": float(coarse.sigma),
        "coarse_theta": json.dumps(
            {
                "period": {str(p): coarse.theta.period[p] for p in pr.points},
                "t_stall": {str(p): coarse.theta.t_stall[p] for p in pr.points},
                "ced": {str(m): coarse.theta.ced[m] for m in pr.moistures},
                "bulk_density": {str(m): v for m, v in coarse.theta.bulk.items()},
            }
        ),
        "fine_log_ratio": json.dumps({f"{mo:g}:{m:g}": v for (mo, m), v in st.S.ratio.items()}),
    }
