"""Read the report's published tables from ``labdata/`` (CSV, ``#`` comment lines)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..errors import InputError

FILES = {
    "plan": "table3_plan.csv",
    "masses": "table3_masses.csv",
    "rpm700": "table4_rpm_700kPa.csv",
    "rpm300_500": "tables5-7_rpm_300-500kPa.csv",
    "ced": "table8_ced.csv",
    "period": "table8_period.csv",
    "sieve": "sieve.csv",
}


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
