"""A processed folder whose calibration names run folders with a series and a
snapshot, as a DEM calibration leaves them, built without LAMMPS: a stand-in
calibration, a run-cache entry per calibrated run at the middle point, and in
each run folder a made-up ``series.nc`` (spin-up to a noisy plateau) and a
JPEG ``snapshot.jpg``."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import xarray as xr

from sandcal.dem.steady import SteadyRule, steady_state

RULE = SteadyRule(t_discard=0.2, batch=0.04, window=3)


def series(plateau: float, seed: int = 0) -> xr.Dataset:
    rng = np.random.default_rng(seed)
    t = np.arange(1, 601) * 0.002
    rpm = plateau * (1 - np.exp(-t / 0.08)) + rng.normal(0, 2.0, t.size)
    ss = steady_state(t, rpm, RULE)
    ds = xr.Dataset(
        {"rpm": ("time", rpm, {"units": "1/min", "long_name": "impeller shaft speed"})},
        coords={"time": ("time", t, {"units": "s", "long_name": "simulated time"})},
    )
    ds.attrs.update(
        steady=int(ss.steady),
        steady_rpm=ss.mean,
        steady_rpm_se=ss.se,
        steady_rule=json.dumps(RULE.__dict__),
    )
    return ds


def jpeg(color=(200, 170, 120), size=(320, 180)) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", size, color).save(buf, format="JPEG")
    return buf.getvalue()


def make_processed(root: Path, *, without_snapshot=(), without_entry=()) -> Path:
    """``root/processed`` with ``calibration.nc`` and the run folders.

    Moistures in *without_snapshot* get a run folder without ``snapshot.jpg``;
    those in *without_entry* no run-cache entry at all.
    """
    from sandcal.calibrate import calibrate
    from sandcal.io.calibration import write_calibration
    from sandcal.io.model_runs import middle_point
    from sandcal.standin import StandIn, make_targets

    processed = root / "processed"
    processed.mkdir(parents=True)
    sim = StandIn()
    cal = calibrate(make_targets(sim, seed=2), sim)
    write_calibration(cal, processed / "calibration.nc")
    point = middle_point(cal)
    runs = processed / "cache" / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    for i, m in enumerate(cal["moisture"].values):
        if float(m) in without_entry:
            continue
        for k in cal["mass"].values:
            key = str(cal["model_sim_key"].sel(moisture=m, mass=k, point=point).values)
            if float(k) <= 0 or not key:
                continue
            folder = processed / "cache" / "dem" / "runs" / key[:16]
            folder.mkdir(parents=True)
            series(150.0 - 5 * float(k), seed=i).to_netcdf(folder / "series.nc")
            if float(m) not in without_snapshot:
                (folder / "snapshot.jpg").write_bytes(jpeg())
            entry = {"key": key, "result": {"status": "ok", "workdir": str(folder)}}
            (runs / f"{key}.json").write_text(json.dumps(entry))
    return processed
