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
