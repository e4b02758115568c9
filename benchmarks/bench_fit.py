"""Benchmark of the fit stage: lines per second for OLS and for the York
errors-in-variables fit, and for the whole ``fit_trendlines``.

    .venv/bin/python benchmarks/bench_fit.py [--lines 100000] [--quick]

The campaign is built directly with numpy (a synth + ingest round trip of
10^5 lines, 7.5 million readings, would take far longer than the fit itself):
per (moisture, run) an initial-state line, per mass a line that drops with
mass, free rotation at the lightest masses and stalls at the heaviest, a true
pressure per step within +/-25 kPa of the gauge mark and normal tachometer
noise: the same structure sandcal.synth writes.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import xarray as xr

from sandcal import schema
from sandcal.fit import fit_trendlines
from sandcal.fit.lines import ols_lines, step_stats, york_lines


def campaign(n_moisture, n_mass, n_run, *, repeats=5, seed=0):
    rng = np.random.default_rng(seed)
    x = np.arange(0.0, 701.0, 50.0)
    moist = np.linspace(0, 8, n_moisture)
    mass = np.linspace(0, 16, n_mass)
    a0 = rng.uniform(-120, -40, (n_moisture, 1, n_run))
    b0 = rng.uniform(0.78, 0.92, (n_moisture, 1, n_run))
    over = np.clip(mass - 5.0, 0, None)[None, :, None]
    a = a0 - 25.0 * over * (1 + moist[:, None, None] / 8)
    b = b0 * np.clip(1 - 0.04 * over, 0.2, None)
    off = rng.uniform(-25, 25, (n_moisture, n_mass, len(x), n_run))
    yt = a[:, :, None, :] + b[:, :, None, :] * (x[None, None, :, None] + off)
    y = yt[..., None] + rng.normal(0, 2.0, yt.shape + (repeats,))
    y = np.where(yt[..., None] <= 0, 0.0, np.round(y, 1)).astype(np.float64)
    ds = xr.Dataset(
        {
            "rpm": (schema.EXPERIMENT_DIMS, y),
            "pressure_error": ((schema.MOISTURE, schema.RUN), np.full((n_moisture, n_run), 25.0)),
        },
        coords={
            schema.MOISTURE: moist,
            schema.MASS: mass,
            schema.PRESSURE: x,
            schema.RUN: np.arange(1, n_run + 1),
            schema.REPEAT: np.arange(1, repeats + 1),
        },
    )
    return ds


def best_of(fn, n):
    best = np.inf
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=100_000, help="lines to fit (default 100000)")
    ap.add_argument("--quick", action="store_true", help="one timing each, not best of 3")
    args = ap.parse_args(argv)
    n_m, n_a = 50, 40
    n_r = max(1, int(np.ceil(args.lines / (n_m * n_a))))
    ds = campaign(n_m, n_a, n_r)
    n_lines = n_m * n_a * n_r
    y = ds["rpm"].transpose("moisture", "mass", "run", "pressure", "repeat").values
    x = ds["pressure"].values
    use = np.isfinite(y) & (y != 0)
    reps = 1 if args.quick else 3
    print(
        f"campaign: {n_lines:,} lines, {y.size:,} readings ({y.nbytes / 1e6:.0f} MB), "
        "built with numpy"
    )

    st = step_stats(y, use)
    t_ols = best_of(lambda: ols_lines(x, step_stats(y, use), pressure_sd=14.4), reps)
    t_york = best_of(lambda: york_lines(x, st, 14.4), reps)
    t_all = best_of(lambda: fit_trendlines(ds), 1)
    res = ols_lines(x, st)
    print(
        f"OLS (closed form, all repeats, with step sums): {n_lines / t_ols:,.0f} lines/s "
        f"({t_ols:.3f} s)"
    )
    print(
        f"York errors-in-variables (ODR equivalent, from step sums): {n_lines / t_york:,.0f} "
        f"lines/s ({t_york:.3f} s)"
    )
    print(
        f"whole fit_trendlines (regimes, both estimators, baselines, pooled): "
        f"{n_lines / t_all:,.0f} lines/s ({t_all:.2f} s)"
    )
    print(f"fitted lines: {int(np.isfinite(res['slope']).sum()):,} of {n_lines:,}")


if __name__ == "__main__":
    main()
