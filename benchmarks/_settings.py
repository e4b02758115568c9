"""Options shared by the benchmark scripts: ``--set SECTION.KEY=VALUE`` (DEM settings
over a preset's) and ``--drive PERIOD,T_STALL``."""

from __future__ import annotations

import argparse


def add_set_option(ap: argparse.ArgumentParser) -> None:
    """Add the repeatable ``--set`` option to *ap*."""
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="a DEM setting over the preset's (e.g. impeller.clearance=0.015), repeatable",
    )


def settings(items: list[str], cfg: dict | None = None) -> dict:
    """*cfg* (a new dict if None) with each ``SECTION.KEY=VALUE`` of *items* set,
    the value as a float."""
    cfg = {} if cfg is None else cfg
    for item in items:
        key, sep, value = item.partition("=")
        sec, dot, name = key.partition(".")
        try:
            if not (sep and dot and sec and name):
                raise ValueError
            number = float(value)
        except ValueError:
            raise SystemExit(
                f"--set {item!r}: expected SECTION.KEY=VALUE, VALUE a number"
            ) from None
        cfg.setdefault(sec, {})[name] = number
    return cfg


def drive(text: str) -> tuple[float, float]:
    """``PERIOD,T_STALL`` ([s], [N m]) of a ``--drive`` option as two positive numbers."""
    try:
        period, t_stall = (float(v) for v in text.split(","))
        if not (period > 0 and t_stall > 0):
            raise ValueError
    except ValueError:
        raise SystemExit(
            f"--drive {text!r}: expected PERIOD,T_STALL, two positive numbers [s],[N m]"
        ) from None
    return period, t_stall


def bulk_density(text: str) -> tuple[float, float]:
    """``MOISTURE:KG_M3`` ([percent], [kg/m^3]) of a ``--bulk-density`` option:
    a moisture content >= 0 and a positive bulk density."""
    try:
        moisture, rho = (float(v) for v in text.split(":"))
        if not (moisture >= 0 and rho > 0):
            raise ValueError
    except ValueError:
        raise SystemExit(
            f"--bulk-density {text!r}: expected MOISTURE:KG_M3, a moisture [%] >= 0 and a "
            "positive bulk density [kg/m^3], e.g. 0:1400"
        ) from None
    return moisture, rho
