"""sandcal: calibrate a coupled DEM + rigid-body impeller model against lab rpm data.

Stages (data flows one way)::

    labdata/ (published tables) -> synth -> raw/ (lab logs) -> ingest -> experiments.nc
      -> fit -> trendlines.nc -> calibrate (LAMMPS) -> calibration.nc -> report
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("sandcal")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
