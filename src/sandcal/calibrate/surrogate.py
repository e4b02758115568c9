"""The surrogate of the sand torque that steers the search.

Every run returns the steady sand torque at its steady speed; a small monotone
surrogate ``T_s(w; m, E) = A(m, E) (1 + beta w)``, anchored per mass and
moisture to the runs made there, turns the torque balance into a closed-form
rpm prediction for any drive.
"""

from __future__ import annotations

import math

import numpy as np

from .runner import Record
from .settings import RAD_PER_RPM, omega

M_REF = 10.0  # reference mass of the surrogate [kg]
CED_SCALE = 1.0e4  # CED scale of the surrogate [J/m^3]
BETA_MIN = -0.01  # lowest relative speed slope of the sand torque [s/rad]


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
            w = omega(r.result.rpm)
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
