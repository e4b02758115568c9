"""Options shared by several commands, defined once."""

from __future__ import annotations

import math

PROCESSED = "processed"


def add_raw(p, help="folder of lab-log session folders (default raw/)"):
    """The positional ``RAW`` folder (default ``raw/``)."""
    p.add_argument("raw", nargs="?", default="raw", help=help)


def add_processed(p, what="output folder"):
    """``--processed DIR`` (default ``processed/``): *what* the folder holds."""
    p.add_argument(
        "--processed", default=PROCESSED, metavar="DIR", help=f"{what} (default processed/)"
    )


def add_labdata(p, help="folder of the study's published tables (default labdata/)"):
    """``--labdata DIR`` (default ``labdata/``)."""
    p.add_argument("--labdata", default="labdata", metavar="DIR", help=help)


def add_preset(p):
    """``--preset``: the DEM preset (``report`` is the old name of ``r3mm``)."""
    p.add_argument(
        "--preset",
        choices=("r3mm", "fast", "smoke", "report"),
        default="fast",
        help="DEM preset: r3mm (the study's 3 mm spheres; 'report' is its old name), "
        "fast (7 mm, default), smoke (10 mm, tests)",
    )


def add_model_config(p):
    """``--model-config FILE``: DEM settings over the preset's."""
    p.add_argument(
        "--model-config",
        default=None,
        metavar="FILE",
        help="TOML file of DEM model settings over the preset's (the keys of "
        "sandcal/dem/defaults.toml, e.g. '[sand]' 'friction = 0.45'; docs/model.md); "
        "part of every run's cache key",
    )


def add_simulator(p):
    """``--simulator``: LAMMPS or the analytic stand-in."""
    p.add_argument(
        "--simulator",
        choices=("dem", "standin"),
        default="dem",
        help="dem: LAMMPS (default); standin: the analytic stand-in (a demonstration "
        "with a known answer, not the rig)",
    )


def add_calibration(p, *, workers: int, workers_help: str):
    """The options of a calibration run: ``--points``, ``--preset``, ``--simulator``,
    ``--workers``."""
    p.add_argument(
        "--points",
        default="300,400,500",
        metavar="P1,P2,...",
        help="pressure points [kPa] (default 300,400,500)",
    )
    add_preset(p)
    add_simulator(p)
    p.add_argument("--workers", type=int, default=workers, metavar="N", help=workers_help)


def floats(text: str, what: str) -> list[float]:
    """Comma-separated finite numbers, or an InputError naming option *what*."""
    from ..errors import InputError

    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        vals = []
    if not vals or any(not math.isfinite(v) for v in vals):
        raise InputError(f"{what} wants comma-separated numbers", value=text)
    return vals
