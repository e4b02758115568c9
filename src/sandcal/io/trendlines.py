"""Read and write ``processed/trendlines.nc`` (the output of ``sandcal fit``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import xarray as xr

from .. import schema as S
from ..errors import InputError
from .atomic import atomic_path, write_netcdf_atomic
from .netcdf import open_product

#: ``product`` attribute that marks a sandcal trendlines file.
PRODUCT = "sandcal trendlines"


def _encodable(ds: xr.Dataset) -> xr.Dataset:
    ds = ds.copy()
    for name in list(ds.variables):
        attrs = ds[name].attrs
        for k, v in list(attrs.items()):
            if isinstance(v, bool | np.bool_):
                attrs[k] = int(v)
        if ds[name].dtype == bool:
            ds[name] = ds[name].astype(np.int8)
    return ds


def write_trendlines(ds: xr.Dataset, dest) -> Path:
    """Write the trendlines Dataset to *dest* (netCDF4) atomically; returns the path."""
    ds = _encodable(ds)
    enc = {}
    for name in ds.data_vars:
        if ds[name].dtype.kind == "f":
            enc[name] = {"zlib": True, "complevel": 4}
    dest = Path(dest)
    if not enc:
        return write_netcdf_atomic(ds, dest)
    with atomic_path(dest, suffix=".nc.tmp") as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=enc)
    return dest


def open_trendlines(path) -> xr.Dataset:
    """Open trendlines.nc, loaded into memory and checked against ``schema.TRENDLINES``.

    Raises
    ------
    InputError
        If the file is missing, is not netCDF, or is not a sandcal trendlines
        file (foreign netCDF, missing variables, wrong dimensions).
    """
    path = Path(path)
    ds = open_product(path, what="trendlines", hint="run 'sandcal fit' first")
    if ds.attrs.get("product") != PRODUCT:
        raise InputError(
            "not a sandcal trendlines file (no attribute product = 'sandcal trendlines')",
            file=path,
            value=ds.attrs.get("product"),
        )
    S.check(ds, S.TRENDLINES, source=os.fspath(path))
    return ds


def rpm_table_csv(tab: xr.Dataset) -> str:
    """The CSV text of ``sandcal fit --at``: ``fit.rpm_at(trend, pressure)`` as rows."""
    from ..fit.spec import REGIME_MEANINGS

    lines = [
        f"# sandcal fit --at {tab.attrs['pressure']:g}: rpm per moisture and mass at "
        f"{tab.attrs['pressure']:g} kPa (gauge), from the trendlines of a campaign; "
        "rpm is the mean over runs, rpm_sd the between-run sd, runs the runs with a value; "
        "rpm_corrected the mean after the initial-state baseline correction; "
        "regime_run<N> is each run's regime at that pressure.",
        "moisture_percent,mass_kg,rpm,rpm_sd,runs,rpm_corrected,"
        + ",".join(f"rpm_run{r}" for r in tab["run"].values)
        + ","
        + ",".join(f"regime_run{r}" for r in tab["run"].values),
    ]

    def f(v):
        return "" if v != v else f"{v:.1f}"

    for m in tab["moisture"].values:
        for a in tab["mass"].values:
            s = tab.sel(moisture=m, mass=a)
            runs = [f(float(v)) for v in s["rpm"].values]
            regs = [REGIME_MEANINGS[int(v)] for v in s["regime"].values]
            lines.append(
                f"{float(m):g},{float(a):g},{f(float(s['pooled_rpm']))},"
                f"{f(float(s['pooled_rpm_sd']))},{int(s['n_runs'])},"
                f"{f(float(s['pooled_rpm_corrected']))}," + ",".join(runs) + "," + ",".join(regs)
            )
    return "\n".join(lines) + "\n"


def write_rpm_table(tab: xr.Dataset, dest) -> Path:
    """Write :func:`rpm_table_csv` of *tab* to *dest* atomically; returns the path."""
    from .atomic import write_text_atomic

    return write_text_atomic(Path(dest), rpm_table_csv(tab))
