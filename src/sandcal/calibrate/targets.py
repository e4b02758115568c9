"""The calibration targets: which (moisture, mass, point) the search fits, and
the no-sand baselines it needs, picked from a ``calibration_targets`` Dataset."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

#: The (moisture [percent], masses [kg]) the study calibrated: 36 points at 3 pressures.
STUDY_SELECTION = {
    0.0: (0.0, 10.0, 12.5, 15.0),
    2.0: (0.0, 7.5, 10.0, 12.5),
    4.0: (0.0, 7.5, 10.0, 12.5),
}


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


def _selection(targets, pts, moistures, masses) -> dict[float, list[float]]:
    """moisture [percent] -> masses [kg] selected (see :func:`select_targets`)."""
    have_m = [float(x) for x in targets["moisture"].values]
    have_k = [float(x) for x in targets["mass"].values]
    if isinstance(masses, str):
        if masses != "contact":
            raise InputError("unknown mass selection rule (use 'contact')", value=masses)
        ms = [float(x) for x in (moistures if moistures is not None else have_m)]
        sel = {m: [0.0, *contact_masses(targets, m, pts)] for m in ms}
    elif isinstance(masses, dict):
        sel = {float(k): [float(x) for x in v] for k, v in masses.items()}
    elif moistures is None and masses is None:
        sel = {
            m: [k for k in ks if k in have_k] for m, ks in STUDY_SELECTION.items() if m in have_m
        }
        if not any(len(v) > 1 for v in sel.values()):
            sel = {m: list(have_k) for m in have_m}
    else:
        ms = [float(x) for x in (moistures if moistures is not None else have_m)]
        for m in ms:
            if m not in have_m:
                raise InputError("moisture not in the targets", value=m)
        if masses is None:
            sel = {m: list(STUDY_SELECTION.get(m, have_k)) for m in ms}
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
    return sel


def _pooled_targets(targets, sel, pts, min_se):
    """The targets with a finite pooled rpm, and the masses kept per moisture."""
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
    return out, kept


def _baselines(targets, pts, kept):
    """The pooled, per-run and per-session no-sand baselines at each point."""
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
    return base, base_se, base_run, base_session


def select_targets(
    targets,
    points: Iterable[float] | None = None,
    moistures: Iterable[float] | None = None,
    masses: Iterable[float] | dict | None = None,
    *,
    min_se: float = 1.0,
) -> Problem:
    """Pick the calibration points from a ``calibration_targets`` Dataset.

    Default selection: the study's (moistures 0/2/4 % with masses
    0/10/12.5/15 kg at 0 % and 0/7.5/10/12.5 kg at 2 and 4 %), restricted to
    what the data hold; where none of it is present, every moisture and mass
    with a valid line.
    """
    pts = [float(p) for p in (points if points is not None else targets["point"].values)]
    missing = [p for p in pts if not np.any(np.isclose(targets["point"].values, p))]
    if missing:
        raise InputError("pressure point not in the targets", value=missing[0])
    sel = _selection(targets, pts, moistures, masses)
    out, kept = _pooled_targets(targets, sel, pts, min_se)
    base, base_se, base_run, base_session = _baselines(targets, pts, kept)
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
