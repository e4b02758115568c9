"""Atomic replacement of output files.

Every output is written to a temporary file in the destination folder and then
moved over the old file with :func:`os.replace`, which is atomic on POSIX. A
command that fails half-way therefore leaves the previous output intact.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(dest: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to *dest*; on success move it over *dest*.

    On any exception the temporary file is removed and *dest* is untouched.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{dest.name}.", suffix=suffix if suffix is not None else ".tmp", dir=dest.parent
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_text_atomic(dest: str | os.PathLike, text: str) -> Path:
    """Write *text* to *dest* atomically and return the path."""
    with atomic_path(dest) as tmp:
        tmp.write_text(text)
    return Path(dest)


# The HDF5 library under netCDF4 is not thread-safe: two threads that write
# netCDF files at the same moment (two DEM runs of a calibration finishing
# together, --workers 2) failed with "NetCDF: HDF error". One lock for all writes.
NETCDF_LOCK = threading.Lock()


def write_netcdf_atomic(ds, dest: str | os.PathLike) -> Path:
    """Write an :class:`xarray.Dataset` to netCDF4 at *dest* atomically (thread-safe)."""
    with atomic_path(dest, suffix=".nc.tmp") as tmp, NETCDF_LOCK:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
    return Path(dest)
