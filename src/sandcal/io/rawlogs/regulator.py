"""``regulator.csv``: the lab sheet, one row each time the regulator is set."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd

from ...errors import InputError
from .records import REGULATOR_COLUMNS, Steps
from .text import _check_header, _check_rows, _first_line, _num, _strip_bom, _strip_trailing_blank


def parse_regulator(data: bytes, file="regulator.csv") -> Steps:
    """Parse the bytes of ``regulator.csv`` into :class:`Steps`.

    Raises
    ------
    InputError
        On a wrong header, a time that does not parse or is not strictly
        increasing, a mass or pressure that does not parse or is negative.
    """
    data = _strip_trailing_blank(_strip_bom(data))
    _check_header(_first_line(data), REGULATOR_COLUMNS, file)
    fast = _regulator_fast(data)
    if fast is not None:
        return fast
    _check_rows(data, len(REGULATOR_COLUMNS), file, optional_last=True)
    try:
        df = pd.read_csv(
            io.BytesIO(data),
            dtype=str,
            keep_default_na=False,
            skip_blank_lines=False,
            index_col=False,
            engine="c",
        )
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(f"not a valid CSV file: {exc}", file=file) from None
    lines = np.arange(len(df)) + 2
    for col in REGULATOR_COLUMNS[:3]:
        empty = (df[col].str.strip() == "").to_numpy()
        if empty.any():
            i = int(np.argmax(empty))
            raise InputError(
                f"missing value in column '{col}'", file=file, line=int(lines[i]), value=""
            )

    times = df["time"].str.strip()
    t = pd.to_datetime(times, format="ISO8601", errors="coerce")
    bad_t = t.isna().to_numpy()
    if bad_t.any():
        i = int(np.argmax(bad_t))
        raise InputError(
            "time is not an ISO 8601 local time", file=file, line=int(lines[i]), value=times.iloc[i]
        )
    if getattr(t.dt, "tz", None) is not None:
        raise InputError(
            "time must be local time without a zone", file=file, line=2, value=times.iloc[0]
        )
    tns = t.to_numpy(dtype="datetime64[ns]")
    back = np.flatnonzero(np.diff(tns) <= np.timedelta64(0, "ns"))
    if back.size:
        i = int(back[0]) + 1
        raise InputError(
            f"time is not after the previous row's ({times.iloc[i - 1]})",
            file=file,
            line=int(lines[i]),
            value=times.iloc[i],
        )

    out = {}
    for col, what in (("added_mass_kg", "added mass [kg]"), ("pressure_kPa", "pressure [kPa]")):
        raw = df[col].str.strip()
        v = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(
                f"{what} is not a number", file=file, line=int(lines[i]), value=raw.iloc[i]
            )
        neg = v < 0
        if neg.any():
            i = int(np.argmax(neg))
            raise InputError(
                f"{what} is negative", file=file, line=int(lines[i]), value=raw.iloc[i]
            )
        out[col] = v
    return Steps(
        time=tns,
        mass=out["added_mass_kg"],
        pressure=out["pressure_kPa"],
        note=df["note"].fillna("").tolist(),
        line=lines,
    )


_TZ_SUFFIX = r"(?:Z|[+-]\d\d:?\d\d)$"


def _regulator_fast(data: bytes) -> Steps | None:
    """Parse a well-formed lab sheet quickly; None if anything looks off (the
    checking path then finds and reports the problem)."""
    # No warnings-as-errors here: ``warnings.catch_warnings`` is not thread-safe
    # and ingest parses sessions in threads. Without ``index_col=False`` a row with
    # too many fields raises ParserError; a time zone is caught by the regex.
    try:
        df = pd.read_csv(
            io.BytesIO(data),
            dtype={
                "time": object,
                "added_mass_kg": np.float64,
                "pressure_kPa": np.float64,
                "note": object,
            },
            keep_default_na=False,
            skip_blank_lines=False,
            engine="c",
        )
        if list(df.columns) != ["time", "added_mass_kg", "pressure_kPa", "note"]:
            return None
        times = df["time"].astype(str)
        if times.str.contains(_TZ_SUFFIX, regex=True).any():
            return None  # a time zone: not local time; the checking path reports it
        tns = np.array(times.to_numpy(), dtype="datetime64[ns]")
    except (ValueError, TypeError, Warning, pd.errors.ParserError, UnicodeDecodeError):
        return None
    mass = df["added_mass_kg"].to_numpy()
    pres = df["pressure_kPa"].to_numpy()
    if np.isnat(tns).any() or not (np.isfinite(mass).all() and np.isfinite(pres).all()):
        return None
    if (mass < 0).any() or (pres < 0).any() or (np.diff(tns) <= np.timedelta64(0, "ns")).any():
        return None
    note = df["note"]
    if note.isna().any():
        return None
    return Steps(
        time=tns, mass=mass, pressure=pres, note=note.tolist(), line=np.arange(len(df)) + 2
    )


def format_regulator(steps: Steps) -> str:
    """The text of ``regulator.csv`` for *steps* (inverse of :func:`parse_regulator`)."""
    notes = steps.note or [""] * len(steps)
    df = pd.DataFrame(
        {
            "time": pd.DatetimeIndex(steps.time).strftime("%Y-%m-%dT%H:%M:%S"),
            "added_mass_kg": [_fmt_mass(m) for m in steps.mass],
            "pressure_kPa": [_num(p) for p in steps.pressure],
            "note": notes,
        }
    )
    return df.to_csv(index=False, lineterminator="\n")


def _fmt_mass(m: float) -> str:
    s = f"{m:.2f}"
    return s if float(s) == m else repr(float(m))
