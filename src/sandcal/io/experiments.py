"""Read and write ``processed/experiments.nc`` (netCDF4, CF conventions).

The file holds ``rpm(moisture, mass, pressure, run, repeat)`` and
``reading_time`` on the same dims, the per-session variables on
``(moisture, run)`` and provenance attributes; see ``schema.EXPERIMENTS``.
It opens with a plain :func:`xarray.open_dataset`. ``repeat`` is an unlimited
dimension, because :class:`ExperimentsWriter` only knows how many repeats
there are once it has read the last tachometer export.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np
import xarray as xr

from .. import schema as S
from .atomic import atomic_path
from .netcdf import open_product

TIME_UNITS = "seconds since 1970-01-01 00:00:00"
TIME_CALENDAR = "proleptic_gregorian"
TIME_FILL = np.iinfo(np.int64).min + 1  # not NaT's integer, which some readers mishandle
REPEAT_CHUNK = 8


def _time_encoding():
    return {
        "units": TIME_UNITS,
        "calendar": TIME_CALENDAR,
        "dtype": "int64",
        "_FillValue": TIME_FILL,
    }


def write_experiments(ds: xr.Dataset, dest) -> Path:
    """Write an in-memory experiments Dataset to *dest* atomically (same layout as
    :class:`ExperimentsWriter`)."""
    S.check(ds, S.EXPERIMENTS, source="experiments dataset")
    enc = {"reading_time": _time_encoding(), "rpm": {"_FillValue": np.nan}}
    for name in ("session_date",):
        if name in ds:
            enc[name] = {"units": "days since 1970-01-01", "calendar": TIME_CALENDAR}
    with atomic_path(dest, suffix=".nc.tmp") as tmp:
        ds.to_netcdf(
            tmp, engine="netcdf4", format="NETCDF4", encoding=enc, unlimited_dims=[S.REPEAT]
        )
    return Path(dest)


class ExperimentsWriter:
    """Write experiments.nc one session slab at a time, then replace *dest* atomically.

    Use as a context manager::

        with ExperimentsWriter(dest, table) as w:
            w.write_session(i_moisture, i_run, rpm_block, time_block)
            w.finish(attrs)

    *table* is the Dataset of coordinates (moisture, mass, pressure, run) and
    per-session variables. If the block raises, the temporary file is removed
    and *dest* is untouched.
    """

    def __init__(self, dest, table: xr.Dataset):
        self.dest = Path(dest)
        self.table = table
        self._ctx = None
        self._nc = None
        self._finished = False
        self.n_repeat = 0
        self.shape: tuple[int, ...] = ()

    def __enter__(self):
        import netCDF4

        self._ctx = atomic_path(self.dest, suffix=".nc.tmp")
        tmp = self._ctx.__enter__()
        try:
            enc = {"session_date": {"units": "days since 1970-01-01", "calendar": TIME_CALENDAR}}
            self.table.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=enc)
            nc = netCDF4.Dataset(tmp, "a")
            self._nc = nc
            nc.createDimension(S.REPEAT, None)
            dims = S.EXPERIMENT_DIMS
            sizes = [nc.dimensions[d].size for d in dims[:4]]
            chunks = (1, max(sizes[1], 1), max(sizes[2], 1), 1, REPEAT_CHUNK)
            rpm = nc.createVariable("rpm", "f8", dims, fill_value=np.nan, chunksizes=chunks)
            rpm.setncatts(
                {"units": S.EXPERIMENTS["rpm"].units, "long_name": S.EXPERIMENTS["rpm"].long_name}
            )
            t = nc.createVariable(
                "reading_time", "i8", dims, fill_value=TIME_FILL, chunksizes=chunks
            )
            t.setncatts(
                {
                    "units": TIME_UNITS,
                    "calendar": TIME_CALENDAR,
                    "long_name": S.EXPERIMENTS["reading_time"].long_name,
                }
            )
            self.shape = tuple(sizes)
        except BaseException as exc:
            self._close()
            self._ctx.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def write_session(self, i_moisture: int, i_run: int, rpm: np.ndarray, time: np.ndarray) -> None:
        """Write one session's dense ``(mass, pressure, repeat)`` blocks."""
        n = rpm.shape[-1]
        self._nc["rpm"][i_moisture, :, :, i_run, :n] = rpm
        secs = time.astype("datetime64[s]").astype(np.int64)
        secs[np.isnat(time)] = TIME_FILL
        self._nc["reading_time"][i_moisture, :, :, i_run, :n] = secs
        self.n_repeat = max(self.n_repeat, n)

    def finish(self, attrs: dict) -> None:
        """Write the ``repeat`` coordinate (1..max seen) and the global attributes."""
        nc = self._nc
        n = max(self.n_repeat, 1)
        rep = nc.createVariable(S.REPEAT, "i8", (S.REPEAT,))
        rep[:] = np.arange(1, n + 1)
        rep.setncatts(
            {"units": S.COORDS[S.REPEAT].units, "long_name": S.COORDS[S.REPEAT].long_name}
        )
        nc.setncatts({k: str(v) for k, v in attrs.items()})
        self.shape = self.shape + (n,)
        self._finished = True

    def _close(self):
        if self._nc is not None:
            with contextlib.suppress(Exception):
                self._nc.close()
            self._nc = None

    def __exit__(self, et, ev, tb):
        self._close()
        if et is None and not self._finished:
            et = RuntimeError
            ev = RuntimeError("ExperimentsWriter left without finish()")
        return self._ctx.__exit__(et, ev, tb)


def open_experiments(path) -> xr.Dataset:
    """Open experiments.nc, loaded into memory, checked against ``schema.EXPERIMENTS``.

    Raises
    ------
    InputError
        If the file is missing, is not netCDF, or is not an experiments file.
    """
    path = Path(path)
    ds = open_product(path, what="experiments", hint="run 'sandcal ingest raw/' first")
    S.check(ds, S.EXPERIMENTS, source=os.fspath(path))
    return ds
