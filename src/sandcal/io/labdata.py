"""Read the study's published tables from ``labdata/`` (CSV, ``#`` comment lines)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..errors import InputError

log = logging.getLogger(__name__)

FILES = {
    "plan": "table3_plan.csv",
    "masses": "table3_masses.csv",
    "rpm700": "table4_rpm_700kPa.csv",
    "rpm300_500": "tables5-7_rpm_300-500kPa.csv",
    "ced": "table8_ced.csv",
    "period": "table8_period.csv",
    "sieve": "sieve.csv",
}

#: the model input that users replace with their own measurement (not a report table)
BULK_DENSITY_FILE = "bulk_density.csv"


@dataclass
class LabTables:
    """The published tables, one DataFrame each (columns as in the CSV files)."""

    plan: pd.DataFrame
    masses: pd.DataFrame
    rpm700: pd.DataFrame
    rpm300_500: pd.DataFrame
    ced: pd.DataFrame
    period: pd.DataFrame
    sieve: pd.DataFrame


def read_table(path) -> pd.DataFrame:
    """One labdata CSV as a DataFrame; raises InputError if missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise InputError("labdata table missing", file=path)
    try:
        return pd.read_csv(path, comment="#", skip_blank_lines=True)
    except (ValueError, pd.errors.ParserError) as exc:
        raise InputError(f"not a readable CSV table: {exc}", file=path) from None


def read_labdata(folder="labdata") -> LabTables:
    """All tables of a ``labdata/`` folder."""
    folder = Path(folder)
    return LabTables(**{k: read_table(folder / v) for k, v in FILES.items()})


def read_bulk_density(path) -> dict[float, float]:
    """Bulk density per moisture content from ``labdata/bulk_density.csv``.

    Returns
    -------
    dict
        moisture [percent] -> bulk density [kg/m^3].

    Raises
    ------
    InputError
        Missing file or columns, or a value that is not a positive number
        (naming the file, the line and the value).
    """
    path = Path(path)
    df = read_table(path)
    need = {"moisture_percent", "bulk_density_kg_m3"}
    if not need <= set(df.columns):
        raise InputError(
            "needs the columns moisture_percent, bulk_density_kg_m3",
            file=path,
            value=list(df.columns),
        )
    lines = _data_lines(path)
    out: dict[float, float] = {}
    for i, (mo, rho) in enumerate(
        zip(df["moisture_percent"], df["bulk_density_kg_m3"], strict=True)
    ):
        line = lines[i] if i < len(lines) else None
        try:
            mo, rho = float(mo), float(rho)
        except (TypeError, ValueError):
            raise InputError("not a number", file=path, line=line, value=f"{mo},{rho}") from None
        if not (rho > 0 and mo >= 0) or rho != rho:
            raise InputError(
                "bulk density must be positive, moisture >= 0", file=path, line=line, value=rho
            )
        if mo in out:
            raise InputError("moisture content given twice", file=path, line=line, value=mo)
        out[mo] = rho
    return out


def bulk_density_table(path=None) -> tuple[dict[float, float], Path | None]:
    """The bulk-density table of *path*, or of ``labdata/bulk_density.csv`` when
    *path* is None.

    Returns the table and the file it came from; ``({}, None)`` (with a warning)
    when no path is given and the default file does not exist, so every bed
    gets the simulator's default bulk density. A given path that is missing or
    bad raises InputError as :func:`read_bulk_density` does.
    """
    path = _bulk_table_path(path)
    if path is None:
        log.warning(
            "no %s: every bed gets the simulator's default bulk density",
            Path("labdata") / BULK_DENSITY_FILE,
        )
        return {}, None
    return read_bulk_density(path), path


def _bulk_table_path(path) -> Path | None:
    """*path*, or ``labdata/bulk_density.csv`` when *path* is None and that
    file exists; None when neither is given."""
    if path is not None:
        return Path(path)
    default = Path("labdata") / BULK_DENSITY_FILE
    return default if default.is_file() else None


#: the optional column of :data:`BULK_DENSITY_FILE` with the bed's mass law
MASS_EXPONENT_COLUMN = "mass_exponent"


def read_bulk_mass_exponent(path) -> dict[float, float]:
    """The bed's mass law per moisture content from the optional column
    ``mass_exponent`` of ``labdata/bulk_density.csv``
    (``Settings.bulk_mass_exponent``): a bed of mass m stands at the density
    ``bulk_density_kg_m3 (m / 10 kg)^mass_exponent``.

    Returns
    -------
    dict
        moisture [percent] -> exponent [1], for the rows whose cell is not
        blank; empty when the file has no such column.

    Raises
    ------
    InputError
        A value that is not a number, or not between -1 and 1 (at 1 or more
        a heavier bed would not stand higher), naming the file, the line and
        the value.
    """
    path = Path(path)
    df = read_table(path)
    if MASS_EXPONENT_COLUMN not in df.columns:
        return {}
    lines = _data_lines(path)
    out: dict[float, float] = {}
    for i, (mo, k) in enumerate(zip(df["moisture_percent"], df[MASS_EXPONENT_COLUMN], strict=True)):
        line = lines[i] if i < len(lines) else None
        if isinstance(k, float) and math.isnan(k):
            continue  # a blank cell: one density at every mass
        try:
            k = float(k)
        except (TypeError, ValueError):
            raise InputError(
                f"{MASS_EXPONENT_COLUMN} is not a number", file=path, line=line, value=k
            ) from None
        if not -1.0 < k < 1.0:
            raise InputError(
                f"{MASS_EXPONENT_COLUMN} must lie between -1 and 1 (at 1 a heavier bed "
                "would not stand higher)",
                file=path,
                line=line,
                value=k,
            )
        if k:
            out[float(mo)] = k
    return out


def bulk_mass_exponent_for(path) -> dict[float, float]:
    """:func:`read_bulk_mass_exponent` of *path*, or of the default
    ``labdata/bulk_density.csv`` where *path* is None and it exists."""
    path = _bulk_table_path(path)
    return read_bulk_mass_exponent(path) if path is not None else {}


def bulk_density_for(path, moistures) -> dict[float, float]:
    """The bulk density per moisture of :func:`bulk_density_table` (*path*, or
    the default file where it exists); every one of *moistures* [percent] must
    have one, else InputError naming the file."""
    table, path = bulk_density_table(path)
    if path is None:
        return table
    lacking = [float(m) for m in moistures if float(m) not in table]
    if lacking:
        msg = f"no bulk density for {lacking[0]:g} % moisture (add a row)"
        raise InputError(msg, file=path, value=lacking[0])
    return table


def read_sand_contact(path) -> dict[float, dict[str, float]]:
    """A sand contact law per moisture content (``sandcal calibrate --sand-contact``).

    A CSV with ``#`` comment lines: the column ``moisture_percent`` and one or
    more of ``friction``, ``wall_friction`` and ``rolling_friction``
    (:data:`~sandcal.seam.SAND_KEYS`, the ``[sand]`` keys of
    ``sandcal/dem/defaults.toml``). A blank cell keeps the model's value
    there; a moisture without a row keeps all of them. For example, the
    study's contact law for dry sand and a smoother, freer-rolling one for
    moist sand::

        moisture_percent,rolling_friction,wall_friction
        2,0.02,0.2
        4,0.02,0.2

    Returns
    -------
    dict
        moisture [percent] -> {key: value} (only the cells given).

    Raises
    ------
    InputError
        Missing file or column, an unknown column, or a value that is not a
        finite number >= 0 (naming the file, the line and the value).
    """
    from ..seam import SAND_KEYS, sand_overrides

    path = Path(path)
    df = read_table(path)
    cols = list(df.columns)
    keys = [c for c in cols if c != "moisture_percent"]
    if "moisture_percent" not in cols or not keys:
        raise InputError(
            f"needs the column moisture_percent and one or more of {', '.join(SAND_KEYS)}",
            file=path,
            value=cols,
        )
    unknown = [c for c in keys if c not in SAND_KEYS]
    if unknown:
        raise InputError(
            f"not a sand contact setting (one of {', '.join(SAND_KEYS)})",
            file=path,
            value=unknown[0],
        )
    lines = _data_lines(path)
    out: dict[float, dict[str, float]] = {}
    for i, row in enumerate(df.itertuples(index=False)):
        line = lines[i] if i < len(lines) else None
        values = dict(zip(cols, row, strict=True))
        try:
            mo = float(values.pop("moisture_percent"))
        except (TypeError, ValueError):
            raise InputError("moisture is not a number", file=path, line=line) from None
        if not mo >= 0:
            raise InputError("moisture must be >= 0", file=path, line=line, value=mo)
        if mo in out:
            raise InputError("moisture content given twice", file=path, line=line, value=mo)
        given = {}
        for k, v in values.items():
            if isinstance(v, str) and not v.strip():
                continue
            try:
                x = float(v)
            except (TypeError, ValueError):
                raise InputError(f"{k} is not a number", file=path, line=line, value=v) from None
            if math.isnan(x):  # a blank cell
                continue
            try:  # the rule of SimParams.sand
                given.update(sand_overrides({k: x}))
            except ValueError as exc:
                raise InputError(str(exc), file=path, line=line, value=x) from None
        out[mo] = given
    return out


def _data_lines(path: Path) -> list[int]:
    """1-based line numbers of the data rows (after comments, blank lines and the header)."""
    nums = [
        i
        for i, text in enumerate(path.read_text().splitlines(), start=1)
        if text.strip() and not text.lstrip().startswith("#")
    ]
    return nums[1:]


@dataclass(frozen=True)
class Study:
    """The study's own calibration, for comparison with sandcal's.

    Attributes
    ----------
    period : dict
        Pressure [kPa] -> period of rotation [s] it used (Table 8 as Table 5 and
        chapter 6 give it: 0.20 s at 300 kPa).
    ced : dict
        Moisture [percent] -> cohesion energy density [J/m^3] (Table 8).
    rms_difference, max_abs_difference : float
        RMS (to 0.1 rpm) and largest absolute difference [1/min] of its model
        against its experiment over the rows of Tables 5-7.
    """

    period: dict[float, float]
    ced: dict[float, float]
    rms_difference: float
    max_abs_difference: float


def read_study(folder="labdata") -> Study:
    """The study's calibration from ``labdata/`` (Tables 8 and 5-7)."""
    folder = Path(folder)
    period = read_table(folder / FILES["period"])
    ced = read_table(folder / FILES["ced"])
    diff = read_table(folder / FILES["rpm300_500"])["difference_rpm"].astype(float)
    return Study(
        period={
            float(p): float(t)
            for p, t in zip(period.pressure_kPa, period.period_of_rotation_text, strict=True)
        },
        ced={
            float(m): float(e) for m, e in zip(ced.moisture_percent, ced.ced_J_per_m3, strict=True)
        },
        rms_difference=round(math.sqrt(float((diff**2).mean())), 1),
        max_abs_difference=float(diff.abs().max()),
    )


def study_if_present(labdata) -> Study | None:
    """The study's calibration from the folder *labdata* (:func:`read_study`),
    or None where *labdata* is None or its tables are absent."""
    if labdata is None:
        return None
    folder = Path(labdata)
    if not all((folder / FILES[k]).is_file() for k in ("period", "ced", "rpm300_500")):
        return None
    return read_study(folder)
