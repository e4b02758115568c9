"""Small stage Datasets with known content for the report tests.

They follow the contracts in DEVELOPERS.md (experiments.nc, the trendline
variables), built by hand so the report can be tested without the stages.
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

MOISTURE = [0.0, 2.0]
MASS = [0.0, 5.0, 10.0]
PRESSURE = np.arange(0.0, 701.0, 50.0)
RUN = [1, 2]
REPEAT = [1, 2, 3, 4, 5]


def true_line(m, mass, run):
    """(intercept [rpm], slope [rpm/kPa]) of the made-up campaign."""
    return -60.0 - 10.0 * mass + 20.0 * (run - 1), 0.8 - 0.02 * mass - 0.05 * m


def experiments(seed: int = 0) -> xr.Dataset:
    rng = np.random.default_rng(seed)
    shape = (len(MOISTURE), len(MASS), len(PRESSURE), len(RUN), len(REPEAT))
    rpm = np.full(shape, np.nan)
    for i, m in enumerate(MOISTURE):
        for j, mass in enumerate(MASS):
            for k, r in enumerate(RUN):
                a, b = true_line(m, mass, r)
                line = np.clip(a + b * PRESSURE, 0, None)
                rpm[i, j, :, k, :] = line[:, None] + rng.normal(0, 3, (len(PRESSURE), 5))
    rpm = np.clip(rpm, 0, None)
    rpm[rpm < 5] = 0.0
    rpm[0, 0, 3, 0, 4] = np.nan  # one OL reading
    t0 = np.datetime64("2020-01-12T09:00:00")
    times = t0 + (np.arange(rpm.size).reshape(shape) * 3).astype("timedelta64[s]")
    dims = ("moisture", "mass", "pressure", "run", "repeat")
    mr = ("moisture", "run")
    ds = xr.Dataset(
        {
            "rpm": (dims, rpm, {"units": "1/min", "long_name": "shaft speed"}),
            "reading_time": (dims, times),
            "pressure_error": (mr, np.full((2, 2), 25.0), {"units": "kPa"}),
            "session_date": (
                mr,
                np.array(
                    [["2020-01-12", "2020-01-13"], ["2020-01-14", "2020-01-15"]],
                    dtype="datetime64[ns]",
                ),
            ),
            "ambient_temperature": (mr, [[38.0, 24.0], [25.0, 26.0]], {"units": "degC"}),
            "source_folder": (mr, np.array([["mc0_r1", "mc0_r2"], ["mc2_r1", "mc2_r2"]])),
        },
        coords={
            "moisture": ("moisture", MOISTURE, {"units": "percent"}),
            "mass": ("mass", MASS, {"units": "kg"}),
            "pressure": ("pressure", PRESSURE, {"units": "kPa"}),
            "run": ("run", RUN),
            "repeat": ("repeat", REPEAT),
        },
        attrs={
            "sandcal_version": "0.1.0",
            "command": "sandcal ingest raw/",
            "created": "2026-12-13T00:00:00+00:00",
            "source_sha256": json.dumps({"mc0_r1/session.toml": "ab" * 32}),
        },
    )
    return ds


def trendlines(r2_low: tuple = (2.0, 10.0, 2)) -> xr.Dataset:
    """slope/intercept/r2 per (moisture, mass, run); one line NaN, one with low R²."""
    shape = (len(MOISTURE), len(MASS), len(RUN))
    slope = np.empty(shape)
    intercept = np.empty(shape)
    for i, m in enumerate(MOISTURE):
        for j, mass in enumerate(MASS):
            for k, r in enumerate(RUN):
                intercept[i, j, k], slope[i, j, k] = true_line(m, mass, r)
    r2 = np.full(shape, 0.98)
    dims = ("moisture", "mass", "run")
    ds = xr.Dataset(
        {
            "slope": (dims, slope, {"units": "1/min/kPa"}),
            "intercept": (dims, intercept, {"units": "1/min"}),
            "r2": (dims, r2, {"units": "1"}),
        },
        coords={"moisture": MOISTURE, "mass": MASS, "run": RUN},
        attrs={"sandcal_version": "0.1.0", "command": "sandcal fit"},
    )
    ds["r2"].loc[dict(moisture=r2_low[0], mass=r2_low[1], run=r2_low[2])] = 0.80
    for v in ("slope", "intercept", "r2"):
        ds[v].loc[dict(moisture=2.0, mass=10.0, run=1)] = np.nan
    return ds
