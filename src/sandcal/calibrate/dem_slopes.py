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

from .settings import is_stalled

log = logging.getLogger(__name__)

CED_STEP_MIN = 5000.0  # the least CED step h [J/m^3]
CED_STEP_REL = 0.5  # h relative to the answer's CED
STAGE = "dem slopes"


def stencil(x0: float, h: float, lo: float = 0.0) -> list[tuple[float, float]]:
    """``(x, weight)`` of the derivative at *x0* from values at *x*: central
    (``x0 -+ h``) where ``x0 - h >= lo``, else forward three-point."""
    if x0 - h >= lo:
        return [(x0 - h, -0.5 / h), (x0 + h, 0.5 / h)]
    return [(x0, -1.5 / h), (x0 + h, 2.0 / h), (x0 + 2 * h, -0.5 / h)]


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


def _plan(st):
    """Per moist point with sand whose bulk density is not calibrated: its key
    and the stencil ``[(params, weight), ...]`` of its CED slope."""
    sets, plan = st.settings, []
    for m in sorted(x for x in st.problem.moistures if x > 0 and x in st.wet_open):
        th = st.verified_at.get(m, st.theta)
        if m in th.bulk:
            log.info("DEM slopes: not at %g %%, whose bulk density is calibrated", m)
            continue
        ced = th.ced.get(m, 0.0)
        h = max(CED_STEP_MIN, CED_STEP_REL * ced)
        inputs = (sets.seed, *sets.run_inputs(m))
        for key in sorted(k for k in st.active if k[0] == m and k[1] > 0):
            runs = [
                (replace(th, ced={**th.ced, m: x}).params(*key, *inputs), w)
                for x, w in stencil(ced, h)
            ]
            plan.append((key, runs))
    return plan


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
    if not st.runner.can_run([r[0] for r in reqs]):
        log.warning("DEM slopes: the run budget (--max-runs) leaves no room for their %d runs",
                    len(reqs))  # fmt: skip
    log.info("DEM slopes: %d runs on the answer's beds, the CED moved", len(reqs))
    st.run(reqs, desc="DEM slopes")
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
