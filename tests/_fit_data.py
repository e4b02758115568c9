"""Small experiments-like Datasets built from known lines, for the fit tests."""

from __future__ import annotations

import numpy as np
import xarray as xr

from sandcal import schema


def make_experiments(
    *,
    moistures=(0.0, 2.0),
    masses=(0.0, 2.5, 7.5, 10.0, 12.5),
    runs=(1, 2),
    pressures=tuple(range(0, 701, 50)),
    repeats=5,
    base_intercept=(-60.0, -110.0),
    base_slope=(0.80, 0.86),
    drop_per_kg=14.0,
    free_up_to=2.5,
    pressure_error=25.0,
    rpm_sd=2.0,
    step_offsets=True,
    seed=0,
):
    """Experiments Dataset from known lines; returns ``(ds, truth)``.

    Run r of every moisture has the initial state ``base_intercept[r] +
    base_slope[r] * p``. A mass above ``free_up_to`` drops it by
    ``drop_per_kg * mass * (1 + moisture/4)`` rpm and flattens the slope a
    little; masses up to ``free_up_to`` turn freely on the initial-state line.
    Each step's true pressure lies uniformly within ``pressure_error`` of the
    gauge reading (one offset for all repeats of the step); each reading adds
    normal noise of ``rpm_sd``. A true rpm <= 0 reads 0 (stall).

    ``truth`` holds the true ``intercept`` and ``slope`` (moisture, mass, run).
    """
    rng = np.random.default_rng(seed)
    M, A, R, P, Q = len(moistures), len(masses), len(runs), len(pressures), repeats
    x = np.asarray(pressures, float)
    ti = np.empty((M, A, R))
    ts = np.empty((M, A, R))
    for i, m in enumerate(moistures):
        for j, a in enumerate(masses):
            for k in range(R):
                bi, bs = base_intercept[k % len(base_intercept)], base_slope[k % len(base_slope)]
                if a <= free_up_to:
                    ti[i, j, k], ts[i, j, k] = bi, bs
                else:
                    ti[i, j, k] = bi - drop_per_kg * a * (1 + m / 4)
                    ts[i, j, k] = bs * (1 - 0.01 * a)
    off = rng.uniform(-pressure_error, pressure_error, (M, A, R, P)) if step_offsets else 0.0
    ptrue = x + off
    yt = ti[..., None] + ts[..., None] * ptrue
    y = yt[..., None] + rng.normal(0, rpm_sd, (M, A, R, P, Q))
    y = np.where(yt[..., None] <= 0, 0.0, np.round(y, 1))
    rpm = np.transpose(y, (0, 1, 3, 2, 4))  # moisture, mass, pressure, run, repeat
    ds = xr.Dataset(
        {
            "rpm": (schema.EXPERIMENT_DIMS, rpm),
            "pressure_error": ((schema.MOISTURE, schema.RUN), np.full((M, R), pressure_error)),
        },
        coords={
            schema.MOISTURE: np.asarray(moistures, float),
            schema.MASS: np.asarray(masses, float),
            schema.PRESSURE: x,
            schema.RUN: np.asarray(runs),
            schema.REPEAT: np.arange(1, Q + 1),
        },
    )
    t0 = np.datetime64("2020-01-12T09:00:00", "s")
    idx = np.arange(rpm.size, dtype="int64").reshape(rpm.shape) * 3
    ds["reading_time"] = (schema.EXPERIMENT_DIMS, t0 + idx.astype("timedelta64[s]"))
    ds["session_date"] = (
        (schema.MOISTURE, schema.RUN),
        np.full((M, R), np.datetime64("2020-01-12", "ns")),
    )
    ds["ambient_temperature"] = ((schema.MOISTURE, schema.RUN), np.full((M, R), 25.0))
    ds["source_folder"] = (
        (schema.MOISTURE, schema.RUN),
        np.array([[f"mc{m:g}_run{r}" for r in runs] for m in moistures]),
    )
    schema.annotate(ds, schema.EXPERIMENTS)
    truth = xr.Dataset(
        {"intercept": (schema.LINE_DIMS, ti), "slope": (schema.LINE_DIMS, ts)},
        coords={d: ds[d] for d in schema.LINE_DIMS},
    )
    return ds, truth
