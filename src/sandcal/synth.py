"""A reconstructed lab campaign in the lab-log format, made from the study's
published tables.

The study's raw logs are not public. What the study publishes is a handful of
trendline values: rpm at 300, 400 and 500 kPa for some masses (Tables 5-7,
"Steady state exp."), rpm at 700 kPa per moisture content and mass (Table 4),
the experiment plan (Table 3) and a description of the regimes. This module
builds, from those tables, a *design*: a linear rpm-against-pressure line per
moisture content and mass, pooled over the runs; then a *campaign*: per run a
day-specific initial-state (motor) line, per step a true pressure near the
gauge mark, and per reading tachometer noise. Everything it writes is
reconstructed, not measured.

Model
-----
For moisture content *w*, added mass *m*, run *r* and true pressure *p* [kPa]
the shaft speed [1/min] is, before noise,

* free rotation (the impeller throws the sand aside; ``m`` up to 7.5 kg dry,
  5 kg moist): the run's initial-state line
  ``n = a0(w) + b0(w) p + d_r(w) p`` clipped at 0;
* sand contact (``sheared``): the design line of ``(w, m)`` shifted by the
  same run offset, ``n = a(w, m) + b(w, m) p + d_r(w) p``, 0 (a stall) where it
  falls to 0 or below;
* ``dried`` (6 %): as sheared, but once the line exceeds the session's
  threshold (200-300 rpm) the sand dries and the shaft returns to the
  initial-state line;
* ``stall`` (8 % above the free-rotation mass): 0 at every pressure.

``d_r(w) = s_r D700(w) / (2 * 700)`` with ``s_r = -1, +1`` for two runs, so the
two runs' mass-0 lines differ by ``D700(w)`` at 700 kPa and the mean over runs
is the design line. The study's odd line (0 %, 10 kg, run 2, a different
slope) is an extra split ``+-delta(p)`` between the runs that keeps the mean,
makes run 1 parallel to its own initial-state line and gives the two runs
drops of about 40 and 90 rpm at 300 kPa.

Each step's true pressure is the gauge mark plus a normal error
(``pressure_sd``, cut at half the gauge resolution); rpm follows the true
pressure, the lab sheet records the mark. Readings get normal noise
(``noise_sd``) and are rounded to the tachometer's 0.1 rpm; a few show ``OL``.
"""

from __future__ import annotations

import datetime as _dt
import logging
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from . import schema as S
from .io.labdata import LabTables
from .io.rawlogs import Readings, SessionMeta, Steps

log = logging.getLogger(__name__)

#: the seed of the committed raw/ campaign
BUNDLED_SEED = 20200112
#: the command that regenerates raw/
REGENERATE = f"sandcal synth raw --seed {BUNDLED_SEED} --force"

FREE, SHEARED, DRIED, STALL = "free", "sheared", "dried", "stall"
REGIMES = (FREE, SHEARED, DRIED, STALL)

#: largest mass [kg] still in free rotation: 7.5 kg dry (section 3.1), else 5.0 kg (2.3)
FREE_MASS_DRY = 7.5
FREE_MASS_MOIST = 5.0
#: moisture contents [percent] where the sand dries at high rpm (section 3.1, 6 %)
DRYING_MOISTURES = (6.0,)
DRY_THRESHOLD = (200.0, 300.0)  # [1/min], "a level between 200 and 300 RPM"
#: from this moisture content [percent] on there is no gradient: free rotation or stall
NO_GRADIENT_FROM = 8.0
#: difference [1/min] between the two runs' initial-state lines at 700 kPa, per moisture.
#: The report: "up to a difference of 160 rpm at 700 kPa"; 6 % is the worst ("around 150").
RUN_SPREAD_700 = {0.0: 60.0, 2.0: 90.0, 4.0: 110.0, 6.0: 160.0, 8.0: 120.0}
#: rpm at 700 kPa of the initial state where no table gives it (8 %): an assumption
ASSUMED_BASE_700 = {8.0: 575.0}
#: the study's odd line: (moisture, mass) -> (run with the different slope, split at 300 kPa)
ODD_LINES = {(0.0, 10.0): (2, 25.0)}

#: dates and ambient temperatures of the reconstructed sessions. Only the 2 % pair is
#: published (section 3.3: 38 degC on 12 January, 24 degC on 13 January); the rest is
#: invented within the study's 25-35 degC.
STUDY_SESSIONS = {
    (0.0, 1): ("2020-01-08", 31.0),
    (0.0, 2): ("2020-01-09", 27.0),
    (2.0, 1): ("2020-01-12", 38.0),
    (2.0, 2): ("2020-01-13", 24.0),
    (4.0, 1): ("2020-01-15", 29.0),
    (4.0, 2): ("2020-01-16", 33.0),
    (6.0, 1): ("2020-01-19", 26.0),
    (6.0, 2): ("2020-01-20", 30.0),
    (8.0, 1): ("2020-01-22", 28.0),
    (8.0, 2): ("2020-01-23", 35.0),
}
MATERIAL = "medium grained sand (TUNRA Bulk Solids)"


# --------------------------------------------------------------------------
# design: pooled lines from the published tables
# --------------------------------------------------------------------------
def _fit_line(p, y):
    p = np.asarray(p, float)
    y = np.asarray(y, float)
    b = np.sum((p - p.mean()) * (y - y.mean())) / np.sum((p - p.mean()) ** 2)
    return float(y.mean() - b * p.mean()), float(b)


def study_design(tables: LabTables) -> xr.Dataset:
    """Pooled rpm lines per (moisture, mass) that reproduce the published tables.

    Rules, per moisture content *w* and mass *m* of the plan (Table 3):

    * mass 0: the initial-state line, an OLS line through the mass-0 values
      of Tables 5-7 and Table 4; where those give fewer than two values, the
      mean slope of the other moisture contents through Table 4's value (or
      ``ASSUMED_BASE_700``).
    * up to the free-rotation mass: the initial-state line (``free``).
    * from ``NO_GRADIENT_FROM`` on: ``stall``.
    * two or more positive values in Tables 5-7: the OLS line through them
      (Table 4 is not used there; it disagrees at 0 % 10 kg and 4 % 7.5/10 kg).
    * otherwise Table 4's value at 700 kPa, with a slope interpolated in mass
      between the lines of the same moisture content fitted above (the
      initial-state slope where there are none).
    * ``dried`` instead of ``sheared`` at ``DRYING_MOISTURES``.

    Returns
    -------
    xarray.Dataset
        ``intercept`` [1/min], ``slope`` [1/min/kPa], ``regime`` and ``source``
        on (moisture, mass); ``base_intercept``, ``base_slope``,
        ``run_spread_700`` on (moisture).
    """
    masses = tables.masses
    moist = np.unique(masses["moisture_percent"].to_numpy(float))
    mass = np.unique(masses["mass_kg"].to_numpy(float))
    t57 = tables.rpm300_500
    t4 = tables.rpm700

    def t4_value(w, m):
        rows = t4[
            (t4.moisture_percent == w) & (t4.mass_from_kg <= m + 1e-9) & (t4.mass_to_kg >= m - 1e-9)
        ]
        v = rows["rpm"].dropna()
        return float(v.iloc[0]) if len(v) else np.nan

    def t57_points(w, m):
        rows = t57[(t57.moisture_percent == w) & np.isclose(t57.mass_kg, m)]
        return rows["pressure_kPa"].to_numpy(float), rows["rpm_exp"].to_numpy(float)

    # initial-state lines
    base = {}
    for w in moist:
        p, y = t57_points(w, 0.0)
        v700 = t4_value(w, 0.0)
        if np.isfinite(v700):
            p, y = np.r_[p, 700.0], np.r_[y, v700]
        if len(p) >= 2:
            base[w] = (*_fit_line(p, y), "tables 5-7 and 4" if len(p) > 1 else "table 4")
    slopes = [b for _, b, _ in base.values()]
    mean_slope = float(np.mean(slopes)) if slopes else 0.85
    for w in moist:
        if w not in base:
            v700 = t4_value(w, 0.0)
            src = "table 4, mean slope"
            if not np.isfinite(v700):
                v700, src = ASSUMED_BASE_700.get(float(w), 550.0), "assumed"
            base[w] = (v700 - mean_slope * 700.0, mean_slope, src)

    shape = (moist.size, mass.size)
    a = np.full(shape, np.nan)
    b = np.full(shape, np.nan)
    regime = np.full(shape, "", dtype=object)
    source = np.full(shape, "", dtype=object)
    for i, w in enumerate(moist):
        planned = set(masses.loc[masses.moisture_percent == w, "mass_kg"].astype(float))
        free_mass = FREE_MASS_DRY if w == 0 else FREE_MASS_MOIST
        a0, b0, bsrc = base[w]
        todo = []
        for j, m in enumerate(mass):
            if m not in planned:
                continue
            if m <= free_mass + 1e-9:
                a[i, j], b[i, j], regime[i, j] = a0, b0, FREE
                source[i, j] = "initial state" + ("" if m == 0 else " (free rotation)")
                continue
            if w >= NO_GRADIENT_FROM:
                regime[i, j], source[i, j] = STALL, "no gradient (section 3.1)"
                continue
            p, y = t57_points(w, m)
            pos = y > 0
            if pos.sum() >= 2:
                a[i, j], b[i, j] = _fit_line(p[pos], y[pos])
                regime[i, j], source[i, j] = SHEARED, "tables 5-7"
            else:
                todo.append(j)
        fitted = [j for j in range(mass.size) if source[i, j] == "tables 5-7"]
        for j in todo:
            m = mass[j]
            v700 = t4_value(w, m)
            if fitted:
                slope = float(np.interp(m, mass[fitted], b[i, fitted]))
                src = "table 4, slope interpolated in mass"
            else:
                slope, src = b0, "table 4, initial-state slope"
            if np.isfinite(v700):
                a[i, j], b[i, j] = v700 - slope * 700.0, slope
                regime[i, j], source[i, j] = SHEARED, src
            else:
                regime[i, j], source[i, j] = STALL, "no value at 700 kPa (table 4 '-')"
        if float(w) in DRYING_MOISTURES:
            regime[i][regime[i] == SHEARED] = DRIED
    dims = (S.MOISTURE, S.MASS)
    ds = xr.Dataset(
        {
            "intercept": (dims, a, {"units": S.RPM_UNITS, "long_name": "pooled line intercept"}),
            "slope": (dims, b, {"units": "1/min/kPa", "long_name": "pooled line slope"}),
            "regime": (dims, regime.astype(str), {"long_name": "regime of the line"}),
            "source": (dims, source.astype(str), {"long_name": "published values used"}),
            "base_intercept": (
                S.MOISTURE,
                [base[w][0] for w in moist],
                {"units": S.RPM_UNITS, "long_name": "initial-state line intercept"},
            ),
            "base_slope": (
                S.MOISTURE,
                [base[w][1] for w in moist],
                {"units": "1/min/kPa", "long_name": "initial-state line slope"},
            ),
            "run_spread_700": (
                S.MOISTURE,
                [RUN_SPREAD_700.get(float(w), 120.0) for w in moist],
                {
                    "units": S.RPM_UNITS,
                    "long_name": "difference of the runs' initial-state lines at 700 kPa",
                },
            ),
        },
        coords={S.MOISTURE: moist, S.MASS: mass},
    )
    ds.attrs["odd_lines"] = repr(ODD_LINES)
    return S.annotate(ds)


def generic_design(moistures, masses, *, free_mass: float = 5.0, spread_700: float = 100.0):
    """A plausible design on any moisture and mass grid (for tests and benchmarks).

    Lines fall by 60 rpm and lose 5 % of the slope per kg above *free_mass*
    [kg]; the initial state is ``-60 + 0.88 p`` less 5 rpm per percent moisture.
    """
    moist = np.asarray(sorted(set(np.asarray(moistures, float))), float)
    mass = np.asarray(sorted(set(np.asarray(masses, float))), float)
    a0 = -60.0 - 5.0 * moist
    b0 = np.full(moist.size, 0.88)
    over = np.clip(mass - free_mass, 0, None)
    a = a0[:, None] - 60.0 * over[None, :]
    b = b0[:, None] * np.clip(1 - 0.05 * over, 0.1, None)[None, :]
    regime = np.where(over > 0, SHEARED, FREE)[None, :].repeat(moist.size, 0)
    dims = (S.MOISTURE, S.MASS)
    return xr.Dataset(
        {
            "intercept": (dims, a, {"units": S.RPM_UNITS}),
            "slope": (dims, b, {"units": "1/min/kPa"}),
            "regime": (dims, regime.astype(str)),
            "source": (dims, np.full(a.shape, "generic", dtype=object).astype(str)),
            "base_intercept": (S.MOISTURE, a0, {"units": S.RPM_UNITS}),
            "base_slope": (S.MOISTURE, b0, {"units": "1/min/kPa"}),
            "run_spread_700": (
                S.MOISTURE,
                np.full(moist.size, float(spread_700)),
                {"units": S.RPM_UNITS},
            ),
        },
        coords={S.MOISTURE: moist, S.MASS: mass},
        attrs={"odd_lines": "{}"},
    )


# --------------------------------------------------------------------------
# campaign
# --------------------------------------------------------------------------
@dataclass
class SynthSession:
    """One reconstructed session: what goes into its folder, and its true pressures."""

    name: str
    meta: SessionMeta
    steps: Steps
    readings: Readings
    true_pressure: np.ndarray  # [kPa] per step


@dataclass
class Campaign:
    sessions: list[SynthSession]
    truth: xr.Dataset
    seed: int
    notes: list[str] = field(default_factory=list)

    @property
    def n_readings(self) -> int:
        return sum(len(s.readings) for s in self.sessions)


def _run_signs(n_runs: int, rng) -> np.ndarray:
    s = np.linspace(-1.0, 1.0, n_runs) if n_runs > 1 else np.zeros(1)
    return rng.permutation(s)


def run_lines(design: xr.Dataset, runs, rng, odd_lines=None) -> xr.Dataset:
    """Per-run true lines: the design lines plus each run's initial-state offset.

    Returns ``intercept``, ``slope``, ``regime`` on (moisture, mass, run) and
    ``base_intercept``, ``base_slope``, ``dry_threshold`` on (moisture, run).
    """
    odd_lines = ODD_LINES if odd_lines is None else odd_lines
    runs = np.asarray(runs, dtype=np.int64)
    moist, mass = design[S.MOISTURE].values, design[S.MASS].values
    nm, nr = moist.size, runs.size
    signs = np.stack([_run_signs(nr, rng) for _ in range(nm)])  # (moisture, run)
    d = signs * design["run_spread_700"].values[:, None] / (2 * 700.0)  # slope offset
    a = np.repeat(design["intercept"].values[:, :, None], nr, axis=2)
    b = design["slope"].values[:, :, None] + d[:, None, :]
    base_a = np.repeat(design["base_intercept"].values[:, None], nr, axis=1)
    base_b = design["base_slope"].values[:, None] + d
    for (w, m), (odd_run, split) in odd_lines.items():
        i = np.flatnonzero(np.isclose(moist, w))
        j = np.flatnonzero(np.isclose(mass, m))
        if not (i.size and j.size and odd_run in runs and nr >= 2):
            continue
        i, j = int(i[0]), int(j[0])
        k = float(design["base_slope"].values[i] - design["slope"].values[i, j])
        # delta(p) = split + k (p - 300): others +delta (parallel to their baseline), odd -delta
        da, db = split - 300.0 * k, k
        sgn = np.where(runs == odd_run, -1.0, 1.0 / (nr - 1))
        a[i, j, :] += sgn * da
        b[i, j, :] += sgn * db
    regime = np.repeat(design["regime"].values[:, :, None], nr, axis=2)
    lo, hi = DRY_THRESHOLD
    thr = rng.uniform(lo, hi, size=(nm, nr))
    dims3 = (S.MOISTURE, S.MASS, S.RUN)
    dims2 = (S.MOISTURE, S.RUN)
    ds = xr.Dataset(
        {
            "intercept": (dims3, a, {"units": S.RPM_UNITS, "long_name": "true line intercept"}),
            "slope": (dims3, b, {"units": "1/min/kPa", "long_name": "true line slope"}),
            "regime": (dims3, regime, {"long_name": "regime: free, sheared, dried or stall"}),
            "base_intercept": (
                dims2,
                base_a,
                {"units": S.RPM_UNITS, "long_name": "true initial-state line intercept"},
            ),
            "base_slope": (
                dims2,
                base_b,
                {"units": "1/min/kPa", "long_name": "true initial-state line slope"},
            ),
            "dry_threshold": (
                dims2,
                thr,
                {"units": S.RPM_UNITS, "long_name": "rpm above which moist sand dries"},
            ),
        },
        coords={S.MOISTURE: moist, S.MASS: mass, S.RUN: runs},
    )
    return S.annotate(ds)


def true_rpm(lines: xr.Dataset, i: int, j: np.ndarray, k: int, p: np.ndarray) -> np.ndarray:
    """Noise-free shaft speed [1/min] at true pressure *p* [kPa] for moisture index *i*,
    mass indices *j* (per value), run index *k*."""
    a = lines["intercept"].values[i, j, k]
    b = lines["slope"].values[i, j, k]
    reg = lines["regime"].values[i, j, k]
    base = lines["base_intercept"].values[i, k] + lines["base_slope"].values[i, k] * p
    line = a + b * p
    out = np.where(reg == FREE, base, line)
    dried = (reg == DRIED) & (line > lines["dry_threshold"].values[i, k])
    out = np.where(dried, base, out)
    out = np.where(reg == STALL, 0.0, out)
    return np.clip(np.nan_to_num(out), 0.0, None)


def _session_timeline(n_steps, counts, new_mass, rng, start):
    """Step start times and reading times [datetime64[s]] of one session."""
    n = int(counts.sum())
    step_of = np.repeat(np.arange(n_steps), counts)
    first = np.r_[0, np.cumsum(counts)[:-1]]
    gaps = rng.integers(2, 6, size=n)  # seconds between readings
    gaps[first[counts > 0]] = rng.integers(15, 41, size=int((counts > 0).sum()))  # settling
    csum = np.cumsum(gaps)
    offset = csum - np.repeat(csum[first] - gaps[first], counts)  # from the step start
    last = np.zeros(n_steps, dtype=np.int64)
    has = counts > 0
    last[has] = offset[first[has] + counts[has] - 1]
    dur = last + rng.integers(25, 61, size=n_steps)  # to the next lab-sheet row
    extra = np.where(new_mass, rng.integers(240, 481, size=n_steps), 0)  # adding sand
    step_t = np.r_[0, np.cumsum(dur[:-1] + extra[1:])]
    t0 = np.datetime64(start, "s")
    return (
        t0 + step_t.astype("timedelta64[s]"),
        t0 + (step_t[step_of] + offset).astype("timedelta64[s]"),
        step_of,
    )


def campaign(
    design: xr.Dataset,
    *,
    runs=(1, 2),
    pressures=None,
    repeats: int = 5,
    seed: int = 0,
    sessions: dict | None = None,
    noise_sd: float = 2.0,
    pressure_sd: float = 8.0,
    pressure_resolution: float = 50.0,
    rpm_resolution: float = 0.1,
    ol_rate: float = 0.002,
    odd_repeat_rate: float = 0.01,
    pre_reading_rate: float = 0.35,
    odd_lines=None,
    start_date: str = "2020-01-08",
) -> Campaign:
    """Simulate the sessions of a campaign on *design* (see :func:`study_design`).

    Parameters
    ----------
    design : xarray.Dataset
        Pooled lines per (moisture, mass); a NaN/empty regime means that mass
        is not in the plan of that moisture content.
    runs : sequence of int
        Run numbers; one session per (moisture, run).
    pressures : array of float, optional
        Gauge marks [kPa] of every mass (default 0 to 700 in steps of 50).
    repeats : int
        Readings per step.
    seed : int
        Seed of the random generator; the campaign is a function of it.
    sessions : dict, optional
        ``(moisture, run) -> (ISO date, ambient temperature [degC])``;
        default one day after another from *start_date*.
    noise_sd : float
        Tachometer noise [1/min].
    pressure_sd : float
        Standard deviation [kPa] of the true pressure about the gauge mark,
        cut at half of *pressure_resolution*.
    ol_rate, odd_repeat_rate, pre_reading_rate : float
        Chance of an ``OL`` reading (per turning reading), of a step with one
        reading more or less (per step), of 1-3 readings before the first
        lab-sheet row (per session).

    Returns
    -------
    Campaign
        The sessions and the truth (:func:`run_lines` plus ``true_pressure``).
    """
    rng = np.random.default_rng(seed)
    pressures = np.arange(0.0, 701.0, 50.0) if pressures is None else np.asarray(pressures, float)
    lines = run_lines(design, runs, rng, odd_lines)
    moist, mass, run_c = lines[S.MOISTURE].values, lines[S.MASS].values, lines[S.RUN].values
    half = pressure_resolution / 2.0
    true_p = np.full((moist.size, mass.size, pressures.size, run_c.size), np.nan)
    out = []
    day = np.datetime64(start_date, "D")
    for i, w in enumerate(moist):
        planned = np.flatnonzero(design["regime"].values[i] != "")
        if planned.size == 0:
            continue
        for k, r in enumerate(run_c):
            if sessions and (float(w), int(r)) in sessions:
                date_s, temp = sessions[(float(w), int(r))]
                date = _dt.date.fromisoformat(date_s)
            else:
                date = (day + len(out)).astype(object)
                temp = float(np.round(rng.uniform(22.0, 36.0), 1))
            jm = np.repeat(planned, pressures.size)
            pm = np.tile(pressures, planned.size)
            n_steps = jm.size
            err = np.clip(rng.normal(0.0, pressure_sd, n_steps), -half, half)
            p_true = np.clip(pm + err, 0.0, None)
            true_p[i, jm, np.tile(np.arange(pressures.size), planned.size), k] = p_true
            counts = np.full(n_steps, repeats, dtype=np.int64)
            odd = rng.random(n_steps) < odd_repeat_rate
            counts[odd] += rng.choice([-1, 1], size=int(odd.sum()))
            counts = np.clip(counts, 0, None)
            new_mass = np.r_[False, np.diff(jm) != 0]
            start = np.datetime64(date, "s") + np.timedelta64(
                int(9 * 3600 + rng.integers(0, 1800)), "s"
            )
            step_t, read_t, step_of = _session_timeline(n_steps, counts, new_mass, rng, start)
            rpm0 = true_rpm(lines, i, jm[step_of], k, p_true[step_of])
            turning = rpm0 > 0
            noisy = rpm0 + rng.normal(0.0, noise_sd, rpm0.size)
            rpm = np.where(
                turning, np.clip(np.round(noisy / rpm_resolution) * rpm_resolution, 0.0, None), 0.0
            )
            rpm = np.round(rpm, 6)
            rpm[turning & (rng.random(rpm.size) < ol_rate)] = np.nan
            if rng.random() < pre_reading_rate:
                n0 = int(rng.integers(1, 4))
                pre_t = (
                    start
                    - np.timedelta64(int(rng.integers(40, 121)), "s")
                    + (np.arange(n0) * 3).astype("timedelta64[s]")
                )
                read_t = np.r_[pre_t, read_t]
                rpm = np.r_[np.zeros(n0), rpm]
            meta = SessionMeta(
                moisture_content=float(w),
                run=int(r),
                date=date,
                ambient_temperature=float(temp),
                material=MATERIAL,
                operator="unknown (reconstructed)",
                notes=f"RECONSTRUCTED by sandcal synth (seed {seed}) from the report's "
                "published tables; not measured",
                pressure_resolution=float(pressure_resolution),
                rpm_resolution=float(rpm_resolution),
            )
            steps = Steps(
                time=step_t.astype("datetime64[ns]"),
                mass=mass[jm].astype(float),
                pressure=pm,
                note=[""] * n_steps,
            )
            readings = Readings(
                time=read_t.astype("datetime64[ns]"),
                rpm=rpm,
                number=np.arange(1, rpm.size + 1, dtype=np.int64),
            )
            name = f"{date.isoformat()}_mc{float(w):g}_run{int(r)}"
            out.append(SynthSession(name, meta, steps, readings, p_true))
    truth = lines.assign(
        true_pressure=(
            (S.MOISTURE, S.MASS, S.PRESSURE, S.RUN),
            true_p,
            {"units": "kPa", "long_name": "true pressure of the step (the gauge shows the mark)"},
        ),
        design_intercept=design["intercept"],
        design_slope=design["slope"],
    ).assign_coords({S.PRESSURE: pressures})
    truth.attrs.update(
        {
            "title": "truth of a campaign reconstructed by sandcal synth (not measured)",
            "seed": int(seed),
            "noise_sd": noise_sd,
            "pressure_sd": pressure_sd,
        }
    )
    return Campaign(sessions=out, truth=S.annotate(truth), seed=int(seed))


def study_campaign(tables: LabTables, seed: int = BUNDLED_SEED) -> Campaign:
    """The reconstructed campaign of the study: Table 3's plan, 2 runs, 5 repeats."""
    return campaign(study_design(tables), runs=(1, 2), seed=seed, sessions=STUDY_SESSIONS)


def readme_text(seed: int, command: str) -> str:
    """The README.md written into a synthesized raw/ folder."""
    return f"""# raw/: a RECONSTRUCTED lab campaign (not measured data)

The study's raw lab logs are not public. Every file in this folder was
**reconstructed** by `sandcal synth` from the values the report publishes
(`labdata/`: Tables 3, 4 and 5-7), not measured. Treat it as a realistic test
campaign, never as lab data.

What was reconstructed: one session folder per moisture content (0, 2, 4, 6,
8 %) and run (1, 2), in the lab-log format (`docs/raw-log-format.md`):
`session.toml`, `regulator.csv` (the lab sheet) and `tachometer.csv` (the
tachometer export). The pooled lines reproduce Tables 5-7 at 300/400/500 kPa
and Table 4 at 700 kPa where Tables 5-7 say nothing; the runs differ by a
day-specific initial-state line; rpm follows a true pressure within +-25 kPa
of the gauge mark that the lab sheet records; each step has 5 readings with
tachometer noise; the regimes (free rotation, stall, drying at 6 %, no gradient
at 8 %) and the odd 0 %, 10 kg, run 2 line follow the report's text. Dates and
temperatures other than the 2 % pair (12 and 13 January 2020, 38 and 24 degC)
are invented.

Regenerate exactly this folder (seed {seed}):

    {command}

The true lines behind it can be written with `--truth processed/synth_truth.nc`.
"""
