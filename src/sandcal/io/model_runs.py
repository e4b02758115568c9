"""The calibrated runs the report shows: one per moisture content at the middle
pressure point, with its time series and its snapshot picture.

A calibration keeps, per (moisture, mass, point), the cache key of the run
behind ``model_rpm`` (``model_sim_key``). The run cache
(``<processed>/cache/runs/<key>.json``) holds that run's result, whose
``workdir`` is the run's folder: ``series.nc`` (time, rpm, torques; its attrs
carry the steady-state rule) and, where the calibration ran with
``numerics.image_final`` on, ``snapshot.jpg`` (LAMMPS ``dump image`` at the end of
the run). Nothing here runs a simulation.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

SNAPSHOT = "snapshot.jpg"
SERIES = "series.nc"


@dataclass
class ModelRun:
    """One calibrated run, its files, or a note why they are missing."""

    moisture: float
    point: float
    mass: float = float("nan")
    key: str = ""
    folder: Path | None = None
    #: ``series.nc`` loaded (an xarray Dataset), or None
    series: object = None
    #: JPEG bytes of ``snapshot.jpg``, or None
    snapshot: bytes | None = None
    note: str = ""


def middle_point(cal) -> float:
    """The middle calibration pressure point [kPa] (the lower middle of an even count)."""
    pts = np.sort(np.asarray(cal["point"].values, float))
    return float(pts[(pts.size - 1) // 2])


def _folder(workdir: str, processed: Path) -> Path | None:
    """The run folder named by a cached result, relative paths tried from the
    current folder, the processed folder's parent and ``<processed>/cache/dem/runs``."""
    if not workdir:
        return None
    p = Path(workdir)
    tries = [p] if p.is_absolute() else [p, processed.parent / p, processed / p]
    tries.append(processed / "cache" / "dem" / "runs" / p.name)
    for t in tries:
        if t.is_dir():
            return t
    return None


def _load(folder: Path, run: ModelRun) -> ModelRun:
    import xarray as xr

    s = folder / SERIES
    if s.is_file():
        try:
            with xr.open_dataset(s) as ds:
                run.series = ds.load()
        except (OSError, ValueError) as exc:
            log.warning("unreadable %s: %s", s, exc)
    j = folder / SNAPSHOT
    if j.is_file():
        run.snapshot = j.read_bytes()
    return run


def find_model_runs(cal, processed) -> list[ModelRun]:
    """Per moisture of calibration *cal*, the calibrated run at the middle point.

    Of the masses with sand that have a run there, the middle one is taken among
    those whose folder holds both files (else among those with a time series,
    else any); a moisture without any usable run comes back with a ``note``.
    """
    processed = Path(processed)
    out = []
    if "model_sim_key" not in cal:
        return out
    point = middle_point(cal)
    runs_dir = processed / "cache" / "runs"
    for m in cal["moisture"].values:
        cands = []
        for k in cal["mass"].values:
            if float(k) <= 0:
                continue
            key = str(cal["model_sim_key"].sel(moisture=m, mass=k, point=point).values)
            if not key or key == "nan":
                continue
            run = ModelRun(float(m), point, float(k), key)
            entry = runs_dir / f"{key}.json"
            try:
                result = json.loads(entry.read_text())["result"]
            except (OSError, ValueError, KeyError, TypeError):
                run.note = f"no cached result {entry}"
                cands.append(run)
                continue
            run.folder = _folder(result.get("workdir") or "", processed)
            if run.folder is None:
                run.note = (
                    "the simulator keeps no run folder (the stand-in)"
                    if not result.get("workdir")
                    else f"run folder {result['workdir']} not found"
                )
            else:
                _load(run.folder, run)
                if run.snapshot is None:
                    run.note = (
                        f"no {SNAPSHOT} in {run.folder}: the run was made without "
                        "numerics.image_final (rerun 'sandcal calibrate' to draw it)"
                    )
            cands.append(run)
        if not cands:
            out.append(
                ModelRun(float(m), point, note=f"no calibrated run with sand at {point:g} kPa")
            )
            continue
        for test in (
            lambda r: r.series is not None and r.snapshot is not None,
            lambda r: r.series is not None,
            lambda r: True,
        ):
            pick = [r for r in cands if test(r)]
            if pick:
                out.append(pick[(len(pick) - 1) // 2])
                break
    return out
