"""The one place that names sandcal's dimensions, variables and units.

Each stage's output is checked against this schema at the boundary between
stages (by the ``io`` layer and the CLI), never deep inside a computation.

Every variable and coordinate carries CF-style ``units`` and ``long_name``.
Units follow UDUNITS spelling (``kPa``, ``kg``, ``percent``, ``1/min`` for rpm).
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import InputError

# --- dimension names -------------------------------------------------------
MOISTURE = "moisture"
MASS = "mass"
PRESSURE = "pressure"
RUN = "run"
REPEAT = "repeat"

EXPERIMENT_DIMS = (MOISTURE, MASS, PRESSURE, RUN, REPEAT)
LINE_DIMS = (MOISTURE, MASS, RUN)

RPM_UNITS = "1/min"  # revolutions per minute in UDUNITS spelling


@dataclass(frozen=True)
class Var:
    units: str
    long_name: str
    dims: tuple[str, ...] | None = None  # None: not checked


COORDS = {
    MOISTURE: Var("percent", "moisture content, wet basis", (MOISTURE,)),
    MASS: Var("kg", "added mass of sand in the drum", (MASS,)),
    PRESSURE: Var("kPa", "air pressure as read on the regulator gauge", (PRESSURE,)),
    RUN: Var("1", "run (repeat of the whole experiment, one day)", (RUN,)),
    REPEAT: Var("1", "tachometer reading number within a step", (REPEAT,)),
}

# --- processed/experiments.nc ----------------------------------------------
EXPERIMENTS = {
    "rpm": Var(RPM_UNITS, "shaft speed read by the photo tachometer", EXPERIMENT_DIMS),
    # reading time is stored as datetime64; CF units are set by the netCDF encoder
    "reading_time": Var("", "time of the tachometer reading (device clock)", EXPERIMENT_DIMS),
    "pressure_error": Var(
        "kPa", "pressure reading error, half the gauge resolution", (MOISTURE, RUN)
    ),
    "session_date": Var("", "date of the session", (MOISTURE, RUN)),
    "ambient_temperature": Var("degC", "ambient temperature during the session", (MOISTURE, RUN)),
    "source_folder": Var("", "raw session folder the values came from", (MOISTURE, RUN)),
}

# --- processed/trendlines.nc (the part later stages rely on) ----------------
TRENDLINES = {
    "slope": Var("1/min/kPa", "OLS slope of rpm against pressure", LINE_DIMS),
    "intercept": Var(RPM_UNITS, "OLS intercept of rpm against pressure", LINE_DIMS),
    "r2": Var("1", "coefficient of determination of the OLS line", LINE_DIMS),
}


def check(ds, spec: dict[str, Var], *, source: str = "dataset") -> None:
    """Raise :class:`InputError` unless *ds* holds every variable of *spec*
    with the expected dimensions."""
    for name, var in spec.items():
        if name not in ds.variables:
            raise InputError(f"missing variable '{name}'", file=source)
        if var.dims is not None and tuple(ds[name].dims) != var.dims:
            raise InputError(
                f"variable '{name}' has dims {tuple(ds[name].dims)}, expected {var.dims}",
                file=source,
            )


def annotate(ds, spec: dict[str, Var] | None = None):
    """Set ``units``/``long_name`` from the schema on every known variable and coordinate.

    Returns *ds* (modified in place) for chaining.
    """
    table = dict(COORDS)
    if spec:
        table.update(spec)
    for name in list(ds.variables):
        if name in table:
            v = table[name]
            if v.units:
                ds[name].attrs["units"] = v.units
            ds[name].attrs["long_name"] = v.long_name
    return ds
