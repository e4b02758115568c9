"""Opening sandcal's netCDF products with clear errors."""

from __future__ import annotations

from pathlib import Path

import xarray as xr

from ..errors import InputError


def open_product(path, *, what: str, hint: str) -> xr.Dataset:
    """Open a netCDF file fully into memory.

    Parameters
    ----------
    path : path-like
        The file.
    what : str
        What the file should be, for messages ("experiments", "trendlines"...).
    hint : str
        What to run when the file is missing.

    Raises
    ------
    InputError
        If the file is missing or is not netCDF.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"no {what} file here; {hint}", file=path)
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return ds.load()
    except (OSError, ValueError) as exc:
        raise InputError(
            f"not a netCDF {what} file ({type(exc).__name__}: {exc})", file=path
        ) from None


def save_figure(ax, dest) -> Path:
    """Save the figure of *ax* as PNG at *dest*, replaced atomically, and close it."""
    import matplotlib.pyplot as plt

    from .atomic import atomic_path

    fig = ax.figure
    fig.tight_layout()
    with atomic_path(dest, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return Path(dest)
