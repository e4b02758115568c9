"""The surrogate of the sand torque that steers the search.

Every run returns the steady sand torque at its steady speed; a small monotone
surrogate ``T_s(w; m, E, rho) = A(m, E, rho) (1 + beta w)``, anchored per mass
and moisture to the runs made there, turns the torque balance into a
closed-form rpm prediction for any drive.

The bulk density ``rho`` of the bed enters as its height and its weight: a
bed of mass ``m`` at ``rho`` stands as high as ``m_eq = m RHO_REF / rho`` of
the reference sand, and weighs ``f = rho / RHO_REF`` times as much per volume,
so ``A = f exp(a0) X^a1 (1 + g E/CED_SCALE)`` with the immersion
``X = ONSET_WIDTH softplus((m_eq/M_REF - s)/ONSET_WIDTH)``: the bed loads the
paddle from an onset mass ``s M_REF`` of the reference sand on (the paddle's
lower edge stands above the floor), smoothly. A looser (moist) bed shifts the
onset to a smaller mass, while cohesion scales the torque at every mass: the
two leave different signatures over the masses, which is what lets stage 3
tell a bulk density from a CED. The anchors correct the level.
"""

from __future__ import annotations

import math

import numpy as np

from .runner import Record
from .settings import RAD_PER_RPM, is_stalled, omega

M_REF = 10.0  # reference mass of the surrogate [kg]
CED_SCALE = 1.0e4  # CED scale of the surrogate [J/m^3]
BETA_MIN = -0.01  # lowest relative speed slope of the sand torque [s/rad]
RHO_REF = 1550.0  # reference bulk density of the surrogate [kg/m^3] (any constant works)
ONSET_WIDTH = 0.05  # width of the smooth onset of immersion, in units of M_REF [1]
ONSET_PRIOR = (0.3, 0.4)  # prior (centre, sd) of the onset s [1]
ONSET_MAX = 1.2  # upper bound of s [1]

#: A calibrated bulk density is rounded to this step [kg/m^3] in the runs it
#: asks for: a bed height step of 0.4 % at 1300 kg/m^3, well inside the DEM
#: noise, so that nearby solutions share one bed fill and one cached run.
BULK_STEP = 5.0


def immersion(x, s):
    """Smooth ``max(x - s, 0)``: ``ONSET_WIDTH softplus((x - s)/ONSET_WIDTH)``."""
    z = (np.asarray(x, float) - s) / ONSET_WIDTH
    return ONSET_WIDTH * np.logaddexp(0.0, z)


def _bulk(bulk) -> float:
    """A run's bulk density [kg/m^3]; 0 (the simulator's default) counts as RHO_REF."""
    return float(bulk) if bulk > 0 else RHO_REF


def stalled_runs(records: list[Record]) -> list:
    """``(mass, ced, bulk, t_stall)`` of the runs with sand that stalled, on the
    search's own bed (a bed-seed replicate may stall where that bed turns):
    the stall memory of :meth:`Surrogate.stall_limit`."""
    return [
        (r.params.mass, r.params.ced, _bulk(r.params.bulk_density), r.params.t_stall)
        for r in records
        if r.ok and r.params.mass > 0 and is_stalled(r.result.rpm) and not r.replicate_of
    ]


def _anchor_line(rows):
    """``(a, b, wm, lo, hi)``: the mean log-ratio *a* of the anchor *rows*
    ``(w, ratio, ...)`` and its slope *b* in ``w`` about their mean speed
    *wm* (ridge 1 in the slope), ``[lo, hi]`` the speeds they span."""
    v = np.asarray(rows, float)
    w_, r_ = v[:, 0], v[:, 1]
    wm = float(np.mean(w_))
    dw = w_ - wm
    b = float(np.sum(dw * (r_ - r_.mean())) / (np.sum(dw**2) + 1.0)) if w_.size > 1 else 0.0
    return (float(r_.mean()), b, wm, float(w_.min()), float(w_.max()))


def bulk_factor(bulk):
    """``rho / RHO_REF``; a bulk density of 0 (the simulator's default) counts as RHO_REF."""
    return np.where(np.asarray(bulk) > 0, np.asarray(bulk, float) / RHO_REF, 1.0)


class Surrogate:
    """Monotone surrogate of the sand torque, fitted to every successful run.

    ``T_s(w; m, E, rho) = f exp(a0) X^a1 (1 + g E/CED_SCALE) (1 + beta w) * k[group, m]``
    with ``f = rho/RHO_REF`` and the immersion ``X`` (see the module notes),
    ``a1, g >= 0`` and ``beta >= BETA_MIN`` (a granular bed may resist less at
    higher speed; the bound keeps the torque balance single-valued at rig speeds);
    ``k`` is the mean ratio of the measured to the
    fitted torque over the runs of the same moisture group and mass (falling
    back to the dry runs of that mass). Stalled runs enter as one-sided
    constraints ``T_s(0) >= T_stall``. With the torque balance
    ``T_stall (1 - w/w0) - c w = T_s(w)`` the steady speed is closed-form.
    """

    #: Lower bound of the CED coefficient ``g`` (the torque rises with the CED;
    #: letting it fall predicts new runs far worse, ``bench_surrogate.py``).
    G_MIN = 0.0

    def __init__(self, records: list[Record], friction: dict, t_guess: float):
        self.friction = friction  # point -> c [N m s], plus None -> global
        self.q = np.array([math.log(max(t_guess, 1e-6) * 0.5), 2.0, 1.0, 0.0, ONSET_PRIOR[0]])
        self.corr: dict = {}
        self.stalls: list = []  # (mass, ced, bulk, t_stall) of the runs that stalled
        self.breakaway = 1.0  # breakaway factor (see _breakaway)
        self.n = 0
        self._fit(records, t_guess)

    def c(self, point):
        return self.friction.get(point, self.friction.get(None, 0.0))

    @staticmethod
    def _A(q, m, ced, bulk=0.0):
        f = bulk_factor(bulk)
        x = immersion(m / (f * M_REF), q[4])
        return f * np.exp(q[0] + q[1] * np.log(x)) * (1.0 + q[2] * ced / CED_SCALE)

    def _fit(self, records, t_guess):
        from scipy.optimize import least_squares

        rows = []
        for r in records:
            p = r.params
            if not r.ok or p.mass <= 0:
                continue
            w = omega(r.result.rpm)
            w0 = 2 * math.pi / p.period
            if w > 1e-6:
                t = r.result.sand_torque
                if not math.isfinite(t):
                    c = self.friction.get(None, 0.0)
                    t = p.t_stall * (1 - w / w0) - c * w
                if t <= 0:
                    continue
                rows.append((p.mass, p.ced, w, t, False, r, p.bulk_density))
            else:
                rows.append((p.mass, p.ced, 0.0, p.t_stall, True, r, p.bulk_density))
        self.n = len(rows)
        self.stalls = stalled_runs(records)
        if not rows:
            return
        m = np.array([x[0] for x in rows])
        e = np.array([x[1] for x in rows])
        w = np.array([x[2] for x in rows])
        t = np.array([x[3] for x in rows])
        st = np.array([x[4] for x in rows])
        rho = np.array([x[6] for x in rows], float)
        s_log = 0.03
        prior_c = np.array([math.log(t_guess * 0.5), 2.0, 1.0, 0.0, ONSET_PRIOR[0]])
        prior_s = np.array([5.0, 3.0, 3.0, 0.05, ONSET_PRIOR[1]])

        def resid(q):
            model = np.log(self._A(q, m, e, rho) * (1 + q[3] * w))
            r = (np.log(t) - model) / s_log
            r = np.where(st, np.minimum(0.0, model - np.log(t)) / s_log, r)
            return np.concatenate([r, (q - prior_c) / prior_s])

        q0 = self.q.copy()
        if np.any(~st):
            q0[0] = float(np.log(np.median(t[~st])))
        else:
            q0[0] = float(np.log(np.max(t)) + 0.5)
        fit = least_squares(
            resid,
            q0,
            bounds=([-30, 0.0, self.G_MIN, BETA_MIN, 0.0], [30, 10.0, 100.0, 1.0, ONSET_MAX]),
            method="trf",
        )
        self.q = fit.x
        # anchoring: log-ratio measured/fitted per (group, mass), linear in w
        self.anchors: dict = {}
        for mm, ee, ww, tt, stalled, r, rr in rows:
            if stalled:
                continue
            ratio = math.log(tt) - float(np.log(self._A(self.q, mm, ee, rr) * (1 + self.q[3] * ww)))
            groups = {tag[0] for tag in r.tags if tag[1] == mm} or {None}
            for g in groups:
                self.anchors.setdefault((g, mm), []).append((ww, ratio, ee, _bulk(rr)))
        self.corr = {k: _anchor_line(v) for k, v in self.anchors.items()}
        self.breakaway = self._breakaway(rows)

    def _breakaway(self, rows) -> float:
        """The breakaway factor: the least multiple >= 1 of the fitted torque at
        rest that stalls every run that stalled, and no more than lets every run
        that turned start (where the two disagree, the runs that turned win)."""
        need, cap = 1.0, math.inf
        for mm, ee, _, _, stalled, r, rr in rows:
            if stalled and r.replicate_of:  # as in the stall memory: the search's own bed
                continue
            groups = sorted((tag[0] for tag in r.tags if tag[1] == mm), key=str) or [None]
            t0 = self.torque0(groups[0], mm, ee, rr)
            if not t0 > 0:
                continue
            ratio = r.params.t_stall / t0
            if stalled:
                need = max(need, ratio)
            else:
                cap = min(cap, ratio)
        return max(1.0, min(need, (1.0 - 1e-6) * cap))

    def _corr(self, group, mass, ced=0.0, bulk=0.0):
        """The anchor ``(a, b, wm, lo, hi)`` of a bed of *mass* [kg] in
        moisture *group*: the log-ratio ``a + b (w - wm)`` of measured to
        fitted torque, *w* clipped to ``[lo, hi]``; the line through every run
        of that group and mass (falling back to the dry runs of that mass),
        whatever their CED and bulk density. (A line weighted by how near a
        run's CED and bulk density are to this bed's, *ced* and *bulk*,
        predicts new runs no better: ``benchmarks/bench_surrogate.py``.)"""
        return self.corr.get((group, mass), self.corr.get((0.0, mass), (0.0, 0.0, 0.0, 0.0, 0.0)))

    def torque(self, group, mass, ced, w, bulk=0.0):
        """Sand torque [N m] at shaft speed *w* [rad/s] for a bed of bulk density
        *bulk* [kg/m^3] (0: the simulator's default)."""
        if mass <= 0:
            return 0.0
        a, b, wm, lo, hi = self._corr(group, mass, ced, bulk)
        k = a + b * (min(max(w, lo), hi) - wm)
        q = self.q
        f = bulk / RHO_REF if bulk > 0 else 1.0  # scalar form of _A (called in loops)
        z = (mass / (f * M_REF) - q[4]) / ONSET_WIDTH
        x = ONSET_WIDTH * (z + math.log1p(math.exp(-z)) if z > 0 else math.log1p(math.exp(z)))
        amp = f * math.exp(q[0] + q[1] * math.log(max(x, 1e-300))) * (1.0 + q[2] * ced / CED_SCALE)
        return amp * (1 + q[3] * w) * math.exp(k)

    def torque0(self, group, mass, ced, bulk=0.0):
        """Sand torque at zero speed [N m] (the stall threshold)."""
        return self.torque(group, mass, ced, 0.0, bulk)

    def stall_limit(self, mass, ced, bulk=0.0) -> float:
        """The largest stall torque [N m] at which a run stalled on a bed that
        resists no more than this one (0 if none): of at most *mass* [kg], at
        most *ced* [J/m^3], and at least this bulk density [kg/m^3] (within the
        runs' rounding, ``BULK_STEP``/2; 0: ``RHO_REF``).

        A bed that stalled the paddle from rest at ``T_stall`` stalls it at any
        weaker motor, and so does a bed that resists more: more sand, more
        cohesion, or the same sand looser (a taller bed: its torque,
        ``rho g d^2`` at the immersed depth ``d = m/(rho A) - clearance``,
        falls with ``rho``). A stalled run is thus a hard bound on the drive,
        which the fitted torque cannot express: it sees the torque of a bed
        that flows, and the torque that starts one from rest is larger (the
        bed must first be broken). Without this memory the search can settle
        on a drive at which its own run stalled (step 13 of
        ``docs/calibration.md``)."""
        b = _bulk(bulk)
        lim = 0.0
        for m, e, rb, t in self.stalls:
            if t > lim and m <= mass and e <= ced and b <= rb + 0.5 * BULK_STEP:
                lim = t
        return lim

    def rpm(self, group, mass, ced, period, t_stall, point, bulk=0.0) -> float:
        """Predicted steady rpm [1/min]: the torque balance solved by Newton steps
        on the locally linearised sand torque; 0 where a run on a bed that
        resists no less stalled at a stall torque no weaker (:meth:`stall_limit`)."""
        w0 = 2 * math.pi / period
        c = self.c(point)
        if mass <= 0:
            return t_stall / (t_stall / w0 + c) / RAD_PER_RPM
        if self.breakaway * self.torque0(group, mass, ced, bulk) >= t_stall:
            return 0.0
        if self.stalls and t_stall <= self.stall_limit(mass, ced, bulk):
            return 0.0
        w = 0.5 * w0
        for _ in range(8):
            t0 = self.torque(group, mass, ced, w, bulk)
            h = 1e-4 * max(w, 1.0)
            t1 = (self.torque(group, mass, ced, w + h, bulk) - t0) / h
            t1 = max(t1, -0.5 * (t_stall / w0 + c))
            w_new = (t_stall - t0 + t1 * w) / (t_stall / w0 + c + t1)
            w_new = min(max(w_new, 0.0), w0)
            if abs(w_new - w) < 1e-9 * w0:
                w = w_new
                break
            w = w_new
        return max(w, 0.0) / RAD_PER_RPM


class LocalSurrogate(Surrogate):
    """The surrogate with each (moisture, mass) anchor weighted by how near a
    run's bed is (``Settings.surrogate = "local"``, ``--surrogate local``): a
    run at CED ``E'`` and bulk density ``rho'`` counts for a bed at ``(E,
    rho)`` with the weight ``exp(-d^2/2)``, ``d^2 = (dx/ced_scale)^2 +
    (du/bulk_scale)^2``, ``x = log(1 + E/1000 J/m^3)``, ``u = log(rho)``; the
    mean is shrunk towards no correction by *prior* pseudo-runs, so a bed far
    from every run takes the global fit. The CED's and the bed height's effect
    may then differ from mass to mass, as the DEM's do (the CED speeds a
    barely covered paddle and slows a buried one: ``benchmarks/dem_slopes.md``).
    It predicted new runs better on step 20's path (29.0 against 38.7 rpm RMS),
    not on step 17's (34.4 against 33.7) nor on the self-consistency
    campaign's (83.1 against 75.0; ``benchmarks/surrogate.md``)."""

    ced_scale, bulk_scale, prior = 0.5, 0.1, 0.5

    def _corr(self, group, mass, ced=0.0, bulk=0.0):
        key = (group, mass) if (group, mass) in self.anchors else (0.0, mass)
        if key not in self.anchors:
            return (0.0, 0.0, 0.0, 0.0, 0.0)
        memo = self.__dict__.setdefault("_memo", {})
        if (key, ced, bulk) not in memo:
            v = np.asarray(self.anchors[key], float)
            w_, r_ = v[:, 0], v[:, 1]
            dx = (np.log1p(v[:, 2] / 1000.0) - math.log1p(ced / 1000.0)) / self.ced_scale
            du = (np.log(v[:, 3]) - math.log(bulk if bulk > 0 else RHO_REF)) / self.bulk_scale
            k = np.exp(-0.5 * (dx**2 + du**2))
            sk = float(k.sum())
            wm = float(np.sum(k * w_) / sk) if sk > 0 else float(np.mean(w_))
            rm = float(np.sum(k * r_) / sk) if sk > 0 else 0.0
            a = float(np.sum(k * r_) / (sk + self.prior)) if sk + self.prior > 0 else 0.0
            dw = w_ - wm
            b = (
                float(np.sum(k * dw * (r_ - rm)) / (np.sum(k * dw**2) + 1.0))
                if w_.size > 1
                else 0.0
            )
            memo[key, ced, bulk] = (a, b, wm, float(w_.min()), float(w_.max()))
        return memo[key, ced, bulk]


#: The surrogates ``Settings.surrogate`` names.
SURROGATES = {"global": Surrogate, "local": LocalSurrogate}
