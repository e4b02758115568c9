"""Reading and writing the calibration result: processed/calibration.nc and
processed/model_vs_experiment.csv (the report's Tables 5-7 as one long table)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import InputError
from .atomic import atomic_path, write_text_atomic
from .netcdf import open_product

PRODUCT = "sandcal calibration"


def _encodable(ds: xr.Dataset) -> xr.Dataset:
    """Object (string) variables as fixed strings; NaN-free."""
    ds = ds.copy()
    for name in list(ds.variables):
        if ds[name].dtype == object:
            ds[name] = ds[name].astype(str)
    return ds


def write_calibration(ds: xr.Dataset, dest) -> Path:
    """Write the calibration Dataset to netCDF at *dest* atomically."""
    ds = _encodable(ds)
    ds.attrs["product"] = PRODUCT
    dest = Path(dest)
    with atomic_path(dest, suffix=".nc.tmp") as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
    return dest


def open_calibration(path) -> xr.Dataset:
    """Open calibration.nc, loaded into memory.

    Raises
    ------
    InputError
        If the file is missing or is not a sandcal calibration file.
    """
    path = Path(path)
    ds = open_product(path, what="calibration", hint="run 'sandcal calibrate' first")
    if ds.attrs.get("product") != PRODUCT:
        raise InputError("not a sandcal calibration file", file=path, value=ds.attrs.get("product"))
    return ds


def _source(sel) -> str:
    """``run`` (a simulation), ``surrogate`` (a multi-fidelity calibration's
    corrected surrogate) or ``""`` (no model value)."""
    if "model_sim_key" not in sel:
        return ""
    from ..calibrate.spec import SURROGATE_KEY

    key = str(sel["model_sim_key"].values)
    return "surrogate" if key == SURROGATE_KEY else ("run" if key else "")


def model_vs_experiment_table(ds: xr.Dataset):
    """Long table (pandas DataFrame): one row per moisture x mass x point."""
    import pandas as pd

    rows = []
    for m in ds["moisture"].values:
        for k in ds["mass"].values:
            for p in ds["point"].values:
                sel = ds.sel(moisture=m, mass=k, point=p)
                e = float(sel["experiment_rpm"])
                if not np.isfinite(e):
                    continue
                rows.append(
                    {
                        "moisture_percent": float(m),
                        "mass_kg": float(k),
                        "point_kPa": float(p),
                        "period_s": float(ds["period"].sel(point=p)),
                        "t_stall_Nm": float(ds["t_stall"].sel(point=p)),
                        "ced_J_m3": float(ds["ced"].sel(moisture=m)) if k > 0 else 0.0,
                        "model_rpm": float(sel["model_rpm"]),
                        "model_rpm_se": float(sel["model_rpm_se"]),
                        "model_beds": float(sel["model_beds"]) if "model_beds" in ds else 1.0,
                        "experiment_rpm": e,
                        "experiment_rpm_se": float(sel["experiment_rpm_se"]),
                        "difference_rpm": float(sel["difference"]),
                        "model_source": _source(sel),
                    }
                )
    return pd.DataFrame(rows)


def write_model_vs_experiment(ds: xr.Dataset, dest) -> Path:
    """Write the model-vs-experiment table as CSV at *dest* atomically."""
    buf = io.StringIO()
    buf.write(
        "# sandcal calibrate: model (simulated steady rpm) vs experiment (baseline-corrected "
        "trendline rpm, pooled over runs); difference = model - experiment [1/min]\n"
    )
    model_vs_experiment_table(ds).to_csv(buf, index=False, float_format="%.6g")
    return write_text_atomic(dest, buf.getvalue())
