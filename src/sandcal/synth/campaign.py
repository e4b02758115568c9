"""The *campaign*: per run a day-specific initial-state line, per step a true
pressure near the gauge mark, per reading tachometer noise; sessions in the
lab-log format and the truth behind them."""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from .. import schema as S
from ..io.labdata import LabTables
from ..io.rawlogs import Readings, SessionMeta, Steps
from .design import DRIED, DRY_THRESHOLD, FREE, ODD_LINES, STALL, study_design

#: the seed of the committed raw/ campaign
BUNDLED_SEED = 20200112
#: the command that regenerates raw/
REGENERATE = f"sandcal synth raw --seed {BUNDLED_SEED} --force"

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
    readings_kw = dict(
        repeats=repeats,
        odd_repeat_rate=odd_repeat_rate,
        noise_sd=noise_sd,
        rpm_resolution=rpm_resolution,
        ol_rate=ol_rate,
        pre_reading_rate=pre_reading_rate,
    )
    out = []
    day = np.datetime64(start_date, "D")
    for i, w in enumerate(moist):
        planned = np.flatnonzero(design["regime"].values[i] != "")
        if planned.size == 0:
            continue
        for k, r in enumerate(run_c):
            date, temp = _session_day(sessions, w, r, day + len(out), rng)
            jm = np.repeat(planned, pressures.size)
            pm = np.tile(pressures, planned.size)
            err = np.clip(rng.normal(0.0, pressure_sd, jm.size), -half, half)
            p_true = np.clip(pm + err, 0.0, None)
            true_p[i, jm, np.tile(np.arange(pressures.size), planned.size), k] = p_true
            step_t, read_t, rpm = _session_readings(
                lines, i, k, jm, p_true, date, rng, **readings_kw
            )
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
                note=[""] * jm.size,
            )
            readings = Readings(
                time=read_t.astype("datetime64[ns]"),
                rpm=rpm,
                number=np.arange(1, rpm.size + 1, dtype=np.int64),
            )
            name = f"{date.isoformat()}_mc{float(w):g}_run{int(r)}"
            out.append(SynthSession(name, meta, steps, readings, p_true))
    truth = _campaign_truth(lines, design, true_p, pressures, seed, noise_sd, pressure_sd)
    return Campaign(sessions=out, truth=truth, seed=int(seed))


def _session_day(sessions, w, r, default_day, rng):
    """(date, ambient temperature [degC]) of the session of moisture *w*, run *r*:
    from *sessions*, else *default_day* and a random temperature."""
    if sessions and (float(w), int(r)) in sessions:
        date_s, temp = sessions[(float(w), int(r))]
        return _dt.date.fromisoformat(date_s), temp
    return default_day.astype(object), float(np.round(rng.uniform(22.0, 36.0), 1))


def _session_readings(
    lines,
    i,
    k,
    jm,
    p_true,
    date,
    rng,
    *,
    repeats,
    odd_repeat_rate,
    noise_sd,
    rpm_resolution,
    ol_rate,
    pre_reading_rate,
):
    """Lab-sheet times, reading times and readings [1/min] of one session.

    *jm* holds the mass index and *p_true* the true pressure [kPa] of each step
    of moisture index *i*, run index *k*.
    """
    n_steps = jm.size
    counts = np.full(n_steps, repeats, dtype=np.int64)
    odd = rng.random(n_steps) < odd_repeat_rate
    counts[odd] += rng.choice([-1, 1], size=int(odd.sum()))
    counts = np.clip(counts, 0, None)
    new_mass = np.r_[False, np.diff(jm) != 0]
    start = np.datetime64(date, "s") + np.timedelta64(int(9 * 3600 + rng.integers(0, 1800)), "s")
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
    return step_t, read_t, rpm


def _campaign_truth(lines, design, true_p, pressures, seed, noise_sd, pressure_sd) -> xr.Dataset:
    """The truth of a campaign: its run lines, the true pressures and the design lines."""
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
    return S.annotate(truth)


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
