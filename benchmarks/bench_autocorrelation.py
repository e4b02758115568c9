"""Is a batch long enough? The rpm's autocorrelation time in finished DEM runs.

    .venv/bin/python benchmarks/bench_autocorrelation.py --preset fast \\
        'processed/cache/dem/runs/*/series.nc' --json tau.json

The steady speed of a run is the mean of its last ``2W`` batch means
(``sandcal.dem.steady``), and its standard error is the scatter of those
batch means over ``sqrt(2W)``. That error is honest only if a batch
(``steady.batch``) is long against the correlation time of the rpm. For each
run folder's ``series.nc`` (a run from rest, one stage), this script takes
the same batches and prints:

- the integrated autocorrelation time tau of the rpm over them
  (``sandcal.dem.steady.autocorrelation_time``), and batch / tau;
- the batch-means standard error, and the one tau gives, ``sd sqrt(tau / T)``,
  and their ratio;
- the lag-1 correlation of the batch means, and its mean over the runs
  (about -1/(2W) for independent batches).

A batch of at least 5 tau keeps neighbouring batch means nearly independent.
Then the two errors agree, up to the 25 % or so that 8 batches allow. It
runs no simulation.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
from pathlib import Path

import numpy as np
import xarray as xr

from sandcal.dem import config as cf
from sandcal.dem.steady import SteadyRule, batch_means, correlation_check, steady_state


def one(path: Path, rule: SteadyRule) -> dict | None:
    """The figures of one ``series.nc``, or None for a stalled or empty run."""
    with xr.open_dataset(path) as ds:
        t, rpm = ds["time"].values, ds["rpm"].values
    ss = steady_state(t, rpm, rule)
    tau, se_tau = correlation_check(t, rpm, rule)
    if not math.isfinite(tau) or abs(ss.mean) < 1.0:  # stalled: no fluctuation to speak of
        return None
    b = batch_means(t, rpm, rule.t_start, rule.batch)[-2 * rule.window :]
    d = b - b.mean()
    lag1 = float(np.sum(d[1:] * d[:-1]) / np.sum(d * d)) if b.size > 2 and d.any() else math.nan
    return {
        "run": path.parent.name,
        "rpm": ss.mean,
        "se_batch": ss.se,
        "tau_s": tau,
        "batch_over_tau": rule.batch / tau,
        "se_tau": se_tau,
        "se_ratio": ss.se / se_tau,
        "batch_lag1": lag1,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("series", nargs="+", help="series.nc files or glob patterns")
    ap.add_argument("--preset", default="fast", help="the preset the runs were made with")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rule = SteadyRule.from_config(cf.resolve(args.preset))
    paths = sorted({Path(p) for pat in args.series for p in glob.glob(pat)})
    rows = [r for r in (one(p, rule) for p in paths) if r is not None]
    print(f"{len(rows)} turning runs of {len(paths)} ({args.preset}, batch {rule.batch} s)")
    for r in rows:
        print(
            f"{r['run']}: {r['rpm']:6.1f} rpm, tau {1e3 * r['tau_s']:6.1f} ms "
            f"(batch = {r['batch_over_tau']:5.1f} tau), se {r['se_batch']:5.2f} (batches) "
            f"{r['se_tau']:5.2f} (tau), ratio {r['se_ratio']:4.2f}, "
            f"lag-1 batch correlation {r['batch_lag1']:+.2f}"
        )
    if rows:
        tau = np.array([r["tau_s"] for r in rows])
        ratio = np.array([r["se_ratio"] for r in rows])
        print(
            f"tau: median {1e3 * np.median(tau):.1f} ms, max {1e3 * tau.max():.1f} ms; "
            f"batch / tau: min {rule.batch / tau.max():.1f}; "
            f"se(batches) / se(tau): median {np.median(ratio):.2f} "
            f"(range {ratio.min():.2f}-{ratio.max():.2f})"
        )
        lag = np.array([r["batch_lag1"] for r in rows])
        n = 2 * rule.window
        print(
            f"lag-1 correlation of the {n} batch means: mean {np.nanmean(lag):+.2f} "
            f"± {np.nanstd(lag, ddof=1) / np.sqrt(np.isfinite(lag).sum()):.2f} "
            f"(independent batches: {-1 / n:+.2f})"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"batch_s": rule.batch, "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
