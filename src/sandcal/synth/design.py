"""The *design*: a pooled rpm-against-pressure line per moisture content and mass,
made from the study's published tables (or a generic one for tests and benchmarks)."""

from __future__ import annotations

import numpy as np
import xarray as xr

from .. import schema as S
from ..io.labdata import LabTables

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
    base = _base_lines(tables, moist)
    shape = (moist.size, mass.size)
    lines = {
        "a": np.full(shape, np.nan),
        "b": np.full(shape, np.nan),
        "regime": np.full(shape, "", dtype=object),
        "source": np.full(shape, "", dtype=object),
    }
    for i, w in enumerate(moist):
        planned = set(masses.loc[masses.moisture_percent == w, "mass_kg"].astype(float))
        _moisture_lines(tables, lines, i, w, mass, planned, base[w])
    return _design_dataset(lines, base, moist, mass)


def _t4_value(t4, w, m) -> float:
    """Table 4's rpm at 700 kPa for moisture *w* and mass *m* (NaN where it gives none)."""
    rows = t4[
        (t4.moisture_percent == w) & (t4.mass_from_kg <= m + 1e-9) & (t4.mass_to_kg >= m - 1e-9)
    ]
    v = rows["rpm"].dropna()
    return float(v.iloc[0]) if len(v) else np.nan


def _t57_points(t57, w, m):
    """Tables 5-7's (pressure [kPa], rpm) for moisture *w* and mass *m*."""
    rows = t57[(t57.moisture_percent == w) & np.isclose(t57.mass_kg, m)]
    return rows["pressure_kPa"].to_numpy(float), rows["rpm_exp"].to_numpy(float)


def _base_lines(tables: LabTables, moist) -> dict:
    """moisture -> (intercept, slope, source) of its initial-state line."""
    t57, t4 = tables.rpm300_500, tables.rpm700
    base = {}
    for w in moist:
        p, y = _t57_points(t57, w, 0.0)
        v700 = _t4_value(t4, w, 0.0)
        if np.isfinite(v700):
            p, y = np.r_[p, 700.0], np.r_[y, v700]
        if len(p) >= 2:
            base[w] = (*_fit_line(p, y), "tables 5-7 and 4" if len(p) > 1 else "table 4")
    slopes = [b for _, b, _ in base.values()]
    mean_slope = float(np.mean(slopes)) if slopes else 0.85
    for w in moist:
        if w not in base:
            v700 = _t4_value(t4, w, 0.0)
            src = "table 4, mean slope"
            if not np.isfinite(v700):
                v700, src = ASSUMED_BASE_700.get(float(w), 550.0), "assumed"
            base[w] = (v700 - mean_slope * 700.0, mean_slope, src)
    return base


def _moisture_lines(tables: LabTables, lines: dict, i, w, mass, planned, base_w) -> None:
    """Fill row *i* (moisture *w*) of *lines* (``a``, ``b``, ``regime``, ``source``)."""
    t57, t4 = tables.rpm300_500, tables.rpm700
    a, b, regime, source = lines["a"], lines["b"], lines["regime"], lines["source"]
    free_mass = FREE_MASS_DRY if w == 0 else FREE_MASS_MOIST
    a0, b0, _ = base_w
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
        p, y = _t57_points(t57, w, m)
        pos = y > 0
        if pos.sum() >= 2:
            a[i, j], b[i, j] = _fit_line(p[pos], y[pos])
            regime[i, j], source[i, j] = SHEARED, "tables 5-7"
        else:
            todo.append(j)
    fitted = [j for j in range(mass.size) if source[i, j] == "tables 5-7"]
    for j in todo:
        m = mass[j]
        v700 = _t4_value(t4, w, m)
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


def _design_dataset(lines: dict, base: dict, moist, mass) -> xr.Dataset:
    """The design lines as a Dataset on (moisture, mass), annotated."""
    dims = (S.MOISTURE, S.MASS)
    ds = xr.Dataset(
        {
            "intercept": (
                dims,
                lines["a"],
                {"units": S.RPM_UNITS, "long_name": "pooled line intercept"},
            ),
            "slope": (dims, lines["b"], {"units": "1/min/kPa", "long_name": "pooled line slope"}),
            "regime": (dims, lines["regime"].astype(str), {"long_name": "regime of the line"}),
            "source": (dims, lines["source"].astype(str), {"long_name": "published values used"}),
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
