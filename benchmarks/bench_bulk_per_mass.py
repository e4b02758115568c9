"""Which bed density would each lab point need? A cache-only probe of the
mass response (issue 9: "where the data can tell it, calibrate the bulk
density"; "you may find a better mechanism").

    python benchmarks/bench_bulk_per_mass.py CALIBRATION.nc --tar CACHE.tar.gz [--tar ...]
        [--cache DIR ...] [--ced-max 1000] [--json out.json]

No DEM run is made. From the run caches given (tarballs of a run cache's
``runs/`` folder, as ``benchmarks/calibrations/*_cache_*.tar.gz``, or run-cache
folders), it takes every successful ``fast`` run of the calibration's model
(its model-code hash) with the model's contact law and at most ``--ced-max``
J/m³ of cohesion, so a bed that differs from another only by its mass and its
bulk density. Each run's steady sand torque is carried to the calibration's
drive at the same pressure point by the torque balance of ``docs/model.md``,
``T_stall (1 - w/w0) - c w = T_s``, with the run's own sand torque held (its
speed dependence is weak near the run's speed, ``surrogate.py``); only runs
whose drive is within 3 % in period and 10 % in stall torque of the answer's
are carried. A stalled run counts where its stall torque is at least the
answer's (the bed stalls there too).

For each target point with sand (moisture, mass, pressure) it then finds the
bulk density at which the model at that mass and drive gives the lab's rpm:
the runs are averaged per bulk density, and the crossing of the target is
interpolated linearly in log(density) between the two densities that bracket
it. Its error carries the target's error and the DEM noise of the two means
(``--noise`` per run, 8.2 rpm, ``BED_SCATTER_RPM["fast"]``) through the local
slope. A crossing outside the densities run is a bound.

Last, per moisture, a power law ``rho(m) = rho_10 (m / 10 kg)^kappa`` is
fitted to the crossings (weighted least squares in log rho; bounds left out):
kappa = 0 is one bulk density at every mass, as the calibration assumes;
kappa > 0 is a bed that stands less high per kilogram the more sand there is
(one compacted by its own weight).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tarfile
from pathlib import Path

import numpy as np
import xarray as xr

from sandcal.calibrate.settings import RAD_PER_RPM

#: what a run must share with the calibration's simulator to be its model
IDENTITY = ("simulator", "preset", "config_hash", "template_hash", "code_hash")


def load_runs(tars, dirs, ident: dict) -> list[dict]:
    """Every run-cache entry of the simulator *ident* (its preset, configuration
    and model code), from tarballs and folders."""
    entries = []
    for t in tars:
        with tarfile.open(t) as tf:
            for m in tf.getmembers():
                if m.isfile() and m.name.endswith(".json"):
                    entries.append(json.loads(tf.extractfile(m).read()))
    for d in dirs:
        for f in sorted(Path(d).glob("runs/*.json")):
            entries.append(json.loads(f.read_text()))
    out, seen = [], set()
    for e in entries:
        p, r = e["params"], e["result"]
        if any(e.get("identity", {}).get(k) != ident.get(k) for k in IDENTITY):
            continue
        if e["key"] in seen or p.get("sand") or r.get("status") != "ok":
            continue
        seen.add(e["key"])
        out.append({**p, **{k: r.get(k) for k in ("rpm", "sand_torque", "rpm_se")}})
    return out


def carried_rpm(run: dict, period: float, t_stall: float, c: float) -> float | None:
    """The run's rpm at another drive (period, t_stall) at the same point, or None."""
    if abs(run["period"] / period - 1) > 0.03 or abs(run["t_stall"] / t_stall - 1) > 0.10:
        return None
    if run["rpm"] < 0.5:  # stalled: the sand holds at least the run's stall torque
        return 0.0 if run["t_stall"] >= t_stall else None
    w0 = 2 * math.pi / period
    w = (t_stall - run["sand_torque"]) / (t_stall / w0 + c)
    return max(w, 0.0) / RAD_PER_RPM


def pooled_levels(levels):
    """``(rho, mean rpm, runs)`` per level, sorted by rho, made monotone: the
    means are fitted by an isotonic (non-decreasing) regression weighted by the
    runs per level, and neighbouring levels that it sets equal are pooled into
    one, at their runs' mean log density. Noise can reverse two close levels
    (0 %, 10 kg: 1530 and 1540 kg/m^3); the model's rpm falls with a looser bed."""
    from scipy.optimize import isotonic_regression

    levels = sorted(levels)
    rho = np.array([lv[0] for lv in levels], float)
    mean = np.array([np.mean(lv[1]) for lv in levels], float)
    n = np.array([len(lv[1]) for lv in levels], float)
    fit = isotonic_regression(mean, weights=n, increasing=True).x
    blocks: list[list[int]] = []
    for i in range(rho.size):
        if blocks and math.isclose(fit[i], fit[blocks[-1][0]], rel_tol=1e-12, abs_tol=1e-9):
            blocks[-1].append(i)
        else:
            blocks.append([i])
    r = np.array(
        [
            rho[b[0]] if len(b) == 1 else math.exp(np.average(np.log(rho[b]), weights=n[b]))
            for b in blocks
        ]
    )
    return r, np.array([fit[b[0]] for b in blocks]), np.array([n[b].sum() for b in blocks])


def crossing(levels, target: float, target_se: float, noise: float) -> dict:
    """The bulk density where the mean rpm over *levels* ``[(rho, [rpm...]), ...]``
    (rising with rho) crosses *target*, interpolated in log rho, with its error."""
    rho, mean, n = pooled_levels(levels)
    out = {"rho_levels": [round(v, 1) for v in rho], "rpm_levels": [round(v, 1) for v in mean]}
    above = mean >= target
    if above.all():
        return out | {"rho": float(rho[0]), "bound": "below"}
    if not above.any():
        return out | {"rho": float(rho[-1]), "bound": "above"}
    # the densest level below the target, then the first level above it beyond that
    i = int(np.nonzero(~above)[0].max())
    js = np.nonzero(above & (np.arange(rho.size) > i))[0]
    if js.size == 0:
        return out | {"rho": float(rho[i]), "bound": "above"}
    j = int(js.min())
    x0, x1 = math.log(rho[i]), math.log(rho[j])
    slope = (mean[j] - mean[i]) / (x1 - x0)  # rpm per unit log rho, > 0
    f = (target - mean[i]) / (mean[j] - mean[i])
    x = x0 + f * (x1 - x0)
    # d x / d target = 1/slope; d x / d mean_i = -(1-f)/slope; d x / d mean_j = -f/slope
    var = target_se**2 + ((1 - f) ** 2 / n[i] + f**2 / n[j]) * noise**2
    se_log = math.sqrt(var) / slope
    return out | {
        "rho": math.exp(x),
        "rho_se": math.exp(x) * se_log,
        "bound": "",
        "bracket": [float(rho[i]), float(rho[j])],
    }


def describe(r: dict) -> str:
    """A crossing in words: the density and its error, or the bound."""
    if r["bound"] == "below":
        return f"< {r['rho']:.0f} (every density run is too fast)"
    if r["bound"] == "above":
        return f"> {r['rho']:.0f} (every density run is too slow)"
    lo, hi = r["bracket"]
    return f"{r['rho']:7.0f} ± {r['rho_se']:4.0f}   (between {lo:.0f} and {hi:.0f})"


def power_law(rows) -> dict:
    """Weighted fit of log rho = log rho_10 + kappa log(m / 10)."""
    pts = [r for r in rows if not r["bound"] and r.get("rho_se")]
    if len({r["mass"] for r in pts}) < 2:
        return {"n": len(pts)}
    x = np.array([math.log(r["mass"] / 10.0) for r in pts])
    y = np.array([math.log(r["rho"]) for r in pts])
    s = np.array([r["rho_se"] / r["rho"] for r in pts])
    w = 1 / s**2
    X = np.column_stack([np.ones_like(x), x])
    cov = np.linalg.inv(X.T @ (X * w[:, None]))
    beta = cov @ (X.T @ (w * y))
    chi2 = float(np.sum(w * (y - X @ beta) ** 2))
    dof = len(pts) - 2
    return {
        "n": len(pts),
        "rho_10": float(math.exp(beta[0])),
        "rho_10_se": float(math.exp(beta[0]) * math.sqrt(cov[0, 0])),
        "kappa": float(beta[1]),
        "kappa_se": float(math.sqrt(cov[1, 1])),
        "chi2_reduced": chi2 / dof if dof > 0 else float("nan"),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("calibration", type=Path, help="a calibration.nc (its drive and targets)")
    ap.add_argument("--tar", type=Path, action="append", default=[])
    ap.add_argument("--cache", type=Path, action="append", default=[])
    ap.add_argument("--ced-max", type=float, default=1000.0)
    ap.add_argument("--noise", type=float, default=8.2, help="DEM noise of one run [rpm]")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    ds = xr.open_dataset(a.calibration)
    ident = json.loads(ds.attrs.get("simulator_identity", "{}"))
    code_hash = ident.get("code_hash")
    runs = load_runs(a.tar, a.cache, ident) if code_hash else []
    if not runs:
        print(f"no fast runs of model {code_hash} in the caches given", file=sys.stderr)
        return 2
    runs = [r for r in runs if r["mass"] > 0 and r["ced"] <= a.ced_max]
    print(f"# {len(runs)} fast runs with sand, CED <= {a.ced_max:g} J/m^3, model {code_hash}")
    rows = []
    for x in ds.moisture.values:
        for m in ds.mass.values:
            for k, p in enumerate(ds.point.values):
                if m <= 0:
                    continue
                tgt = float(ds.experiment_rpm.sel(moisture=x, mass=m, point=p))
                tse = float(ds.experiment_rpm_se.sel(moisture=x, mass=m, point=p))
                if not math.isfinite(tgt):
                    continue
                per, ts = float(ds.period[k]), float(ds.t_stall[k])
                c = float(ds.friction_coefficient[k])
                by_rho: dict = {}
                for r in runs:
                    if r["mass"] != m:
                        continue
                    w = carried_rpm(r, per, ts, c)
                    if w is not None:
                        by_rho.setdefault(float(r["bulk_density"]), []).append(w)
                if len(by_rho) < 2:
                    continue
                cr = crossing(sorted(by_rho.items()), tgt, tse, a.noise)
                rows.append(
                    {"moisture": float(x), "mass": float(m), "point": float(p), "target": tgt}
                    | {"target_se": tse, "n_runs": sum(map(len, by_rho.values()))}
                    | cr
                )
    print("moisture  mass  point  lab rpm      bulk density the model needs [kg/m^3]   runs")
    for r in rows:
        print(
            f"{r['moisture']:6.0f} {r['mass']:6.1f} {r['point']:6.0f} "
            f"{r['target']:6.1f} ± {r['target_se']:4.1f}   {describe(r):44s} {r['n_runs']:4d}"
        )
    fits = {}
    print("\nper moisture: rho(m) = rho_10 (m/10 kg)^kappa, weighted, bounds left out")
    for x in ds.moisture.values:
        f = power_law([r for r in rows if r["moisture"] == float(x)])
        fits[float(x)] = f
        if "kappa" in f:
            one = float(ds.bulk_density.sel(moisture=x))
            print(
                f"{x:4.0f} %: rho_10 {f['rho_10']:.0f} ± {f['rho_10_se']:.0f} kg/m^3, "
                f"kappa {f['kappa']:.2f} ± {f['kappa_se']:.2f}, "
                f"reduced chi2 {f['chi2_reduced']:.2f} ({f['n']} crossings); "
                f"the calibration's one density: {one:.0f}"
            )
        else:
            print(f"{x:4.0f} %: {f['n']} crossings, too few masses for a fit")
    if a.json:
        a.json.write_text(json.dumps({"rows": rows, "fits": fits}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
