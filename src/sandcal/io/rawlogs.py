"""Read and write lab-log session folders (lab log format, version 1, revision 1.1).

A session folder holds ``session.toml`` (what the operator wrote),
``regulator.csv`` (the lab sheet: one row each time the regulator is set) and
``tachometer.csv`` (the photo tachometer's memory export: one row per
reading). The format is specified in ``docs/raw-log-format.md``; this module
keeps to it exactly and reports every malformed value as an
:class:`~sandcal.errors.InputError` naming the file, the line and the value.

The tachometer parser is the hot path of ``sandcal ingest``: it uses the C
engine of :func:`pandas.read_csv` and validates with vectorised numpy. Only
when the fast path fails does a slower path look for the first bad line, so
that the message can name it.
"""

from __future__ import annotations

import datetime as _dt
import io
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..gauge import pressure_error
from .checksum import sha256_bytes

SESSION_FILE = "session.toml"
REGULATOR_FILE = "regulator.csv"
TACHOMETER_FILE = "tachometer.csv"
SESSION_FILES = (SESSION_FILE, REGULATOR_FILE, TACHOMETER_FILE)

REGULATOR_COLUMNS = ["time", "added_mass_kg", "pressure_kPa", "note"]
TACHOMETER_COLUMNS = ["No.", "Date", "Time", "RPM"]
OVERLOAD = "OL"  # the tachometer's "no valid reading"

DEFAULT_PRESSURE_RESOLUTION = 50.0  # [kPa]
DEFAULT_RPM_RESOLUTION = 0.1  # [1/min]
DEFAULT_RPM_MAX = 99999.0  # [1/min] the tachometer's display range (format 1.1)
UTF8_BOM = b"\xef\xbb\xbf"  # a file may start with it (format 1.1); readers ignore it


# --------------------------------------------------------------------------
# data holders
# --------------------------------------------------------------------------
@dataclass
class SessionMeta:
    """What ``session.toml`` says about one session."""

    moisture_content: float  # [percent], wet basis
    run: int
    date: _dt.date
    ambient_temperature: float | None = None  # [degC]
    material: str = ""
    operator: str = ""
    notes: str = ""
    pressure_resolution: float = DEFAULT_PRESSURE_RESOLUTION  # [kPa]
    rpm_resolution: float = DEFAULT_RPM_RESOLUTION  # [1/min]
    rpm_max: float = DEFAULT_RPM_MAX  # [1/min] a reading above it is an error

    @property
    def pressure_error(self) -> float:
        """Reading error of the gauge [kPa] (:func:`sandcal.gauge.pressure_error`)."""
        return pressure_error(self.pressure_resolution)


@dataclass
class Steps:
    """The lab sheet: one row per regulator setting, in time order.

    ``line`` holds the 1-based line number in the file of each row.
    """

    time: np.ndarray  # datetime64[ns]
    mass: np.ndarray  # [kg] cumulative added mass
    pressure: np.ndarray  # [kPa] gauge reading
    note: list[str] = field(default_factory=list)
    line: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time)


@dataclass
class Readings:
    """The tachometer export. ``rpm`` is NaN where the device showed ``OL``.

    The reading in row ``i`` sits on line ``i + 2`` of the file.
    """

    time: np.ndarray  # datetime64[ns]
    rpm: np.ndarray  # float64 [1/min]
    number: np.ndarray  # int64, the device's running index

    def __len__(self) -> int:
        return len(self.time)

    @property
    def overload(self) -> np.ndarray:
        """True where the device showed no valid reading (``OL``)."""
        return np.isnan(self.rpm)


@dataclass
class SessionLog:
    """One parsed session folder."""

    folder: Path
    meta: SessionMeta
    steps: Steps
    readings: Readings | None
    sha256: dict[str, str] = field(default_factory=dict)  # file name -> hex digest


# --------------------------------------------------------------------------
# session.toml
# --------------------------------------------------------------------------
def _key_line(text: str, key: str, table: str | None = None) -> int | None:
    """1-based line of ``key = ...`` in *text* (inside ``[table]`` if given)."""
    current = None
    pat = re.compile(rf"^\s*{re.escape(key)}\s*=")
    for i, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        m = re.match(r"^\[\s*([^\]]+?)\s*\]", s)
        if m:
            current = m.group(1)
            continue
        if pat.match(raw) and (table is None or current == table):
            return i
    return None


def _table_line(text: str, table: str) -> int | None:
    for i, raw in enumerate(text.splitlines(), start=1):
        if re.match(rf"^\s*\[\s*{re.escape(table)}\s*\]", raw):
            return i
    return None


def parse_session_toml(text: str, file="session.toml") -> SessionMeta:
    """Parse the text of ``session.toml``.

    Raises
    ------
    InputError
        On invalid TOML, a missing required key (``moisture_content``, ``run``,
        ``date``) or a value of the wrong kind.
    """
    text = text.removeprefix("\ufeff")  # a byte-order mark (format 1.1)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"line (\d+)", msg)
        line = int(m.group(1)) if m else None
        bad = None
        if line is not None:
            lines = text.splitlines()
            if 0 < line <= len(lines):
                bad = lines[line - 1].strip()
        what = f"not valid TOML: {msg}"
        if bad is not None and re.match(r"^\s*date\s*=", bad):
            what = f"'date' is not a valid TOML date such as 2020-01-12 ({msg})"
        raise InputError(what, file=file, line=line, value=bad) from None

    sess = doc.get("session")
    if not isinstance(sess, dict):
        raise InputError("missing [session] table", file=file)
    sline = _table_line(text, "session")

    def need(key):
        if key not in sess:
            raise InputError(f"missing required key 'session.{key}'", file=file, line=sline)
        return sess[key]

    def bad(key, what, value, table="session"):
        raise InputError(
            f"'{table}.{key}' {what}", file=file, line=_key_line(text, key, table), value=value
        )

    mc = need("moisture_content")
    if isinstance(mc, bool) or not isinstance(mc, int | float) or not math.isfinite(mc):
        bad("moisture_content", "must be a number [percent]", mc)
    if not 0 <= mc <= 100:
        bad("moisture_content", "must lie between 0 and 100 percent", mc)

    run = need("run")
    if isinstance(run, bool) or not isinstance(run, int) or run < 1:
        bad("run", "must be an integer >= 1", run)

    date = need("date")
    if isinstance(date, _dt.datetime) or not isinstance(date, _dt.date):
        bad("date", "must be a TOML date such as 2020-01-12", date)

    temp = sess.get("ambient_temperature")
    if temp is not None and (
        isinstance(temp, bool) or not isinstance(temp, int | float) or not math.isfinite(temp)
    ):
        bad("ambient_temperature", "must be a number [degC]", temp)

    strings = {}
    for key in ("material", "operator", "notes"):
        v = sess.get(key, "")
        if not isinstance(v, str):
            bad(key, "must be a string", v)
        strings[key] = v

    inst = doc.get("instruments", {})
    if not isinstance(inst, dict):
        raise InputError(
            "[instruments] must be a table", file=file, line=_key_line(text, "instruments")
        )
    res = {}
    for key, default in (
        ("pressure_resolution", DEFAULT_PRESSURE_RESOLUTION),
        ("rpm_resolution", DEFAULT_RPM_RESOLUTION),
        ("rpm_max", DEFAULT_RPM_MAX),
    ):
        v = inst.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            bad(key, "must be a positive number", v, table="instruments")
        res[key] = float(v)

    return SessionMeta(
        moisture_content=float(mc),
        run=int(run),
        date=date,
        ambient_temperature=None if temp is None else float(temp),
        **strings,
        **res,
    )


def format_session_toml(meta: SessionMeta) -> str:
    """The text of ``session.toml`` for *meta* (inverse of :func:`parse_session_toml`)."""

    def q(s: str) -> str:
        return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'

    lines = [
        "[session]",
        f"moisture_content = {meta.moisture_content!r}        # percent, wet basis",
        f"run = {meta.run}",
        f"date = {meta.date.isoformat()}",
    ]
    if meta.ambient_temperature is not None:
        lines.append(f"ambient_temperature = {float(meta.ambient_temperature)!r}    # degC")
    lines += [
        f"material = {q(meta.material)}",
        f"operator = {q(meta.operator)}",
        f"notes = {q(meta.notes)}",
        "",
        "[instruments]",
        f"pressure_resolution = {_num(meta.pressure_resolution)}      # kPa between readable marks",
        f"rpm_resolution = {_num(meta.rpm_resolution)}          # rpm",
    ]
    if meta.rpm_max != DEFAULT_RPM_MAX:
        lines.append(f"rpm_max = {_num(meta.rpm_max)}          # rpm, the tachometer's range")
    lines.append("")
    return "\n".join(lines)


def _num(x: float) -> str:
    x = float(x)
    return str(int(x)) if x.is_integer() else repr(x)


# --------------------------------------------------------------------------
# regulator.csv
# --------------------------------------------------------------------------
def _check_header(first_line: str, expected: list[str], file) -> None:
    got = [c.strip() for c in first_line.rstrip("\r\n").split(",")]
    if got != expected:
        raise InputError(
            f"header must be '{','.join(expected)}'", file=file, line=1, value=first_line.strip()
        )


def _first_line(data: bytes) -> str:
    end = data.find(b"\n")
    head = data if end < 0 else data[:end]
    return head.decode("utf-8", errors="replace")


def _strip_bom(data: bytes) -> bytes:
    """*data* without a leading UTF-8 byte-order mark (line numbers do not change)."""
    return data[len(UTF8_BOM) :] if data.startswith(UTF8_BOM) else data


def _strip_trailing_blank(data: bytes) -> bytes:
    if data.endswith((b"\n\n", b"\r\n\r\n", b"\n\r\n", b" ", b"\t")):
        data = data.rstrip() + b"\n"
    return data


def _check_rows(data: bytes, ncols: int, file, *, optional_last: bool = False) -> None:
    """Slow path: raise InputError at the first line that is not UTF-8 or has the
    wrong number of fields (quotes respected). A blank line is left to the caller."""
    import csv

    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError("not UTF-8 text", file=file, line=line) from None
    reader = csv.reader(io.StringIO(text, newline=""))
    for row in reader:
        if not row or (len(row) == ncols - 1 and optional_last):
            continue
        if len(row) != ncols:
            raise InputError(
                f"expected {ncols} comma-separated fields, found {len(row)}",
                file=file,
                line=reader.line_num,
                value=",".join(row),
            )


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


# --------------------------------------------------------------------------
# tachometer.csv
# --------------------------------------------------------------------------
_COLON = ord(":")
_ZERO = ord("0")


def _parse_hms(time_str: np.ndarray) -> np.ndarray | None:
    """Seconds of day from ``HH:MM:SS`` strings; None if any is malformed."""
    try:
        b = np.asarray(time_str, dtype="S9")
    except (UnicodeEncodeError, ValueError):
        return None
    u = b.view(np.uint8).reshape(-1, 9)
    d = u[:, [0, 1, 3, 4, 6, 7]].astype(np.int64) - _ZERO
    ok = (
        (u[:, 2] == _COLON)
        & (u[:, 5] == _COLON)
        & (u[:, 8] == 0)
        & ((d >= 0) & (d <= 9)).all(axis=1)
    )
    if not ok.all():
        return None
    h = d[:, 0] * 10 + d[:, 1]
    m = d[:, 2] * 10 + d[:, 3]
    s = d[:, 4] * 10 + d[:, 5]
    if (h > 23).any() or (m > 59).any() or (s > 59).any():
        return None
    return h * 3600 + m * 60 + s


def _parse_dates(date_str) -> tuple[np.ndarray, int | None]:
    """Day numbers (datetime64[D] as int) per row from ``YYYY/MM/DD`` strings.

    Returns ``(days, first_bad_row)``; *first_bad_row* is None when all parse.
    """
    codes, uniques = pd.factorize(date_str, sort=False)
    days = np.empty(len(uniques), dtype=np.int64)
    for k, u in enumerate(uniques):
        try:
            if not re.fullmatch(r"\d{4}/\d{2}/\d{2}", u):
                raise ValueError(u)
            d = _dt.datetime.strptime(u, "%Y/%m/%d").date()
        except (ValueError, TypeError):
            bad_rows = np.flatnonzero(codes == k)
            return np.empty(0, np.int64), int(bad_rows[0])
        days[k] = np.datetime64(d, "D").astype(np.int64)
    return days[codes], None


def _fast_clock(data: bytes, n_rows: int) -> np.ndarray | None:
    """Reading times [ns since 1970] straight from the bytes of a plain export.

    Works on the raw bytes with numpy: every data line must hold exactly three
    commas, a 10-character ``YYYY/MM/DD`` date and an 8-character ``HH:MM:SS``
    time. Returns None when the file does not look like that (quotes, odd
    widths, bad digits); the caller then takes the slower, checking path.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    if n_rows == 0 or (buf == ord('"')).any():
        return None
    start = int(np.argmax(buf == 10)) + 1  # after the header line
    body = buf[start:]
    ends = np.flatnonzero(body == 10)
    if body.size and body[-1] != 10:
        ends = np.append(ends, body.size)
    if ends.size != n_rows:
        return None
    commas = np.flatnonzero(body == 44)
    if commas.size != 3 * n_rows:
        return None
    c = commas.reshape(n_rows, 3)
    line_start = np.concatenate(([0], ends[:-1] + 1))
    if ((c[:, 0] <= line_start) | (c[:, 2] >= ends)).any():
        return None
    if ((c[:, 1] - c[:, 0] != 11) | (c[:, 2] - c[:, 1] != 9)).any():
        return None
    # every byte offset of the body seen as the start of an 8-byte word: one
    # gather fetches a whole HH:MM:SS field, two a YYYY/MM/DD field
    words = np.ndarray(shape=(body.size - 7,), dtype="<u8", buffer=body, strides=(1,))
    return _clock_words(words, c, n_rows)


def _clock_words(words: np.ndarray, c: np.ndarray, n_rows: int) -> np.ndarray | None:
    """ns since 1970 of each row from its date and time fields; None if one is bad.

    *words* views the file body as an 8-byte word at every byte offset, *c* holds
    the three comma positions of each row.
    """
    clock = words[c[:, 1] + 1].view(np.uint8).reshape(n_rows, 8)
    d = clock.astype(np.int16) - _ZERO
    colon = _COLON - _ZERO
    if not ((d[:, 2] == colon) & (d[:, 5] == colon)).all():
        return None
    dig = d[:, [0, 1, 3, 4, 6, 7]]
    if ((dig < 0) | (dig > 9)).any():
        return None
    h = dig[:, 0] * 10 + dig[:, 1]
    m = dig[:, 2] * 10 + dig[:, 3]
    sec = dig[:, 4] * 10 + dig[:, 5]
    if (h > 23).any() or (m > 59).any() or (sec > 59).any():
        return None
    head = words[c[:, 0] + 1]  # YYYY/MM/
    tail = words[c[:, 0] + 3]  # YY/MM/DD
    if (head == head[0]).all() and (tail == tail[0]).all():  # one day: the usual case
        hu, tu = head[:1], tail[:1]
        codes, uniques = np.zeros(n_rows, dtype=np.intp), np.zeros(1, dtype=np.int64)
    else:
        hc, hu = pd.factorize(head)
        tc, tu = pd.factorize(tail)
        codes, uniques = pd.factorize(hc.astype(np.int64) * len(tu) + tc)
    days = np.empty(len(uniques), dtype=np.int64)
    for k, u in enumerate(uniques):
        text = (
            np.uint64(hu[u // len(tu)]).tobytes() + np.uint64(tu[u % len(tu)]).tobytes()[6:]
        ).decode("ascii", errors="replace")
        if not re.fullmatch(r"\d{4}/\d{2}/\d{2}", text):
            return None
        try:
            day = _dt.date(int(text[:4]), int(text[5:7]), int(text[8:10]))
        except ValueError:
            return None
        days[k] = np.datetime64(day, "D").astype(np.int64)
    secs = h.astype(np.int64) * 3600 + m * 60 + sec
    return (days[codes] * 86400 + secs) * 1_000_000_000


def parse_tachometer(
    data: bytes, file="tachometer.csv", *, rpm_max: float = DEFAULT_RPM_MAX
) -> Readings:
    """Parse the bytes of ``tachometer.csv`` into :class:`Readings`.

    ``OL`` becomes NaN; ``0.0`` stays 0. *rpm_max* is the session's
    ``[instruments] rpm_max`` [1/min]: a reading above it is an error (a
    reading equal to it is kept).

    Raises
    ------
    InputError
        On a wrong header, a value that does not parse, a reading above
        *rpm_max*, or a reading time earlier than the one before it.
    """
    data = _strip_trailing_blank(_strip_bom(data))
    _check_header(_first_line(data), TACHOMETER_COLUMNS, file)
    try:
        df = pd.read_csv(
            io.BytesIO(data),
            usecols=[0, 3],
            dtype={"No.": np.int64, "RPM": np.float64},
            na_values={"RPM": [OVERLOAD]},
            keep_default_na=False,
            skip_blank_lines=False,
            engine="c",
        )
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError):
        _tachometer_find_error(data, file)
        raise  # pragma: no cover - _tachometer_find_error always raises
    n = len(df)
    if n == 0:
        return Readings(np.empty(0, "datetime64[ns]"), np.empty(0, float), np.empty(0, np.int64))
    rpm = df["RPM"].to_numpy()
    if (rpm < 0).any() or np.isinf(rpm).any():
        _tachometer_find_error(data, file)
    above = rpm > rpm_max  # NaN (OL) compares False
    if above.any():
        i = int(np.argmax(above))
        row = data.split(b"\n", i + 2)[i + 1].decode("utf-8", errors="replace")
        raise InputError(
            f"RPM is above the tachometer's range (rpm_max = {_num(rpm_max)} rpm)",
            file=file,
            line=i + 2,
            value=row.rstrip("\r").rsplit(",", 1)[-1].strip(),
        )
    t = _fast_clock(data, n)
    if t is None:  # unusual layout: check every row, parse the two text columns with pandas
        _check_rows(data, len(TACHOMETER_COLUMNS), file)
        cols = pd.read_csv(
            io.BytesIO(data),
            usecols=[1, 2],
            dtype=str,
            keep_default_na=False,
            skip_blank_lines=False,
            engine="c",
        )
        secs = _parse_hms(cols["Time"].str.strip().to_numpy())
        days, bad_row = _parse_dates(cols["Date"].str.strip().to_numpy())
        if secs is None or bad_row is not None:
            _tachometer_find_error(data, file)
        t = (days * 86400 + secs) * 1_000_000_000
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        i = int(back[0]) + 1
        prev, this = (
            np.datetime_as_string(t[j].astype("datetime64[ns]").astype("datetime64[s]"))
            for j in (i - 1, i)
        )
        raise InputError(
            f"reading time goes backwards (previous reading {prev.replace('T', ' ')})",
            file=file,
            line=i + 2,
            value=this.replace("T", " "),
        )
    return Readings(time=t.view("datetime64[ns]"), rpm=rpm, number=df["No."].to_numpy())


def _tachometer_find_error(data: bytes, file) -> None:
    """Slow path: find and raise the first malformed value in a tachometer export."""
    _check_rows(data, len(TACHOMETER_COLUMNS), file)
    try:
        df = pd.read_csv(
            io.BytesIO(data), dtype=str, keep_default_na=False, skip_blank_lines=False, engine="c"
        )
    except pd.errors.ParserError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise InputError(
            f"not a valid CSV row: {exc}", file=file, line=int(m.group(1)) if m else None
        ) from None
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError("not UTF-8 text", file=file, line=line) from None
    first: list[tuple[int, str, str]] = []  # (row, message, value)

    def note(mask, msg, col):
        idx = np.flatnonzero(mask)
        if idx.size:
            i = int(idx[0])
            first.append((i, msg, df[col].iat[i]))

    blank = (df.apply(lambda c: c.str.strip() == "")).all(axis=1).to_numpy()
    if blank.any():
        i = int(np.argmax(blank))
        first.append((i, "empty line", ""))
    num = df["No."].str.strip()
    note(
        ~num.str.fullmatch(r"[+-]?\d+").to_numpy(dtype=bool) & ~blank,
        "No. is not an integer",
        "No.",
    )
    d = df["Date"].str.strip()
    dt = pd.to_datetime(d, format="%Y/%m/%d", errors="coerce")
    dok = dt.notna().to_numpy() & d.str.fullmatch(r"\d{4}/\d{2}/\d{2}").to_numpy(dtype=bool)
    note(~dok & ~blank, "Date is not a YYYY/MM/DD date", "Date")
    tt = df["Time"].str.strip()
    tok = pd.to_datetime(tt, format="%H:%M:%S", errors="coerce").notna().to_numpy()
    tok = tok & tt.str.fullmatch(r"\d{2}:\d{2}:\d{2}").to_numpy(dtype=bool)
    note(~tok & ~blank, "Time is not a HH:MM:SS time", "Time")
    r = df["RPM"].str.strip()
    rv = pd.to_numeric(r.where(r != OVERLOAD, "nan"), errors="coerce").to_numpy(dtype=float)
    rok = (np.isfinite(rv) & (rv >= 0)) | (r == OVERLOAD).to_numpy()
    note(~rok & ~blank, "RPM is not a reading (a number >= 0 or OL)", "RPM")
    if not first:  # pragma: no cover - the fast path failed for a reason found above
        raise InputError("could not be read", file=file)
    i, msg, value = min(first, key=lambda x: x[0])
    raise InputError(msg, file=file, line=i + 2, value=value)


def format_tachometer(readings: Readings) -> str:
    """The text of ``tachometer.csv`` for *readings* (inverse of :func:`parse_tachometer`).

    RPM is written with one decimal (the device's 0.1 rpm resolution); NaN as ``OL``.
    """
    stamps = np.datetime_as_string(np.asarray(readings.time).astype("datetime64[s]")).tolist()
    rows = [
        f"{i},{d[:4]}/{d[5:7]}/{d[8:10]},{d[11:19]},{OVERLOAD if r != r else f'{r:.1f}'}"
        for i, d, r in zip(
            np.asarray(readings.number).tolist(),
            stamps,
            np.asarray(readings.rpm).tolist(),
            strict=True,
        )
    ]
    return ",".join(TACHOMETER_COLUMNS) + "\n" + "".join(r + "\n" for r in rows)


# --------------------------------------------------------------------------
# session folders
# --------------------------------------------------------------------------
def find_sessions(raw_dir) -> list[Path]:
    """Session folders of *raw_dir*: every sub-folder not starting with ``.``, sorted.

    Raises
    ------
    InputError
        If *raw_dir* is not a folder, holds no session, or a sub-folder lacks one
        of the three files.
    """
    raw_dir = Path(raw_dir)
    if not raw_dir.is_dir():
        raise InputError("not a folder of lab-log sessions", file=raw_dir)
    folders = sorted(p for p in raw_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
    for f in folders:
        for name in SESSION_FILES:
            if not (f / name).is_file():
                raise InputError(f"session folder lacks {name}", file=f / name)
    if not folders:
        raise InputError(
            "holds no session folder (each needs session.toml, regulator.csv, tachometer.csv)",
            file=raw_dir,
        )
    return folders


def _read(path: Path) -> tuple[bytes, str]:
    data = path.read_bytes()
    return data, sha256_bytes(data)


def read_session(folder, *, readings: bool = True, display=None) -> SessionLog:
    """Read and check one session folder.

    Parameters
    ----------
    folder : path
        The session folder.
    readings : bool
        Also read and hash ``tachometer.csv`` (the large file). Without it the
        file is not opened (``readings`` is None and its hash is missing).
    display : path, optional
        How to name the folder in messages (default: *folder* as given).
    """
    folder = Path(folder)
    shown = Path(display) if display is not None else folder
    sha = {}
    data, sha[SESSION_FILE] = _read(folder / SESSION_FILE)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError("not UTF-8 text", file=shown / SESSION_FILE, line=line) from None
    meta = parse_session_toml(text, file=shown / SESSION_FILE)
    data, sha[REGULATOR_FILE] = _read(folder / REGULATOR_FILE)
    steps = parse_regulator(data, file=shown / REGULATOR_FILE)
    rd = None
    if readings:
        data, sha[TACHOMETER_FILE] = _read(folder / TACHOMETER_FILE)
        rd = parse_tachometer(data, file=shown / TACHOMETER_FILE, rpm_max=meta.rpm_max)
    return SessionLog(folder=folder, meta=meta, steps=steps, readings=rd, sha256=sha)


def write_session(folder, meta: SessionMeta, steps: Steps, readings: Readings) -> Path:
    """Write one session folder (used by ``sandcal synth``; never on raw data)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SESSION_FILE).write_text(format_session_toml(meta))
    (folder / REGULATOR_FILE).write_text(format_regulator(steps))
    (folder / TACHOMETER_FILE).write_text(format_tachometer(readings))
    return folder


SYNTH_MARKER = "RECONSTRUCTED"


def write_campaign(dest, sessions, readme: str, *, force: bool = False) -> Path:
    """Write reconstructed session folders and a README.md as folder *dest*.

    The folder is built next to *dest* and swapped in at the end, so a failure
    leaves a previous *dest* as it was. An existing *dest* is replaced only
    when it is empty or was itself written by this function (its README.md
    says ``RECONSTRUCTED``), or with ``force=True``: lab data are never
    overwritten by accident.

    Parameters
    ----------
    sessions : iterable
        Objects with ``name``, ``meta``, ``steps`` and ``readings``.
    """
    import shutil
    import tempfile

    dest = Path(dest)
    if dest.exists() and not force:
        entries = [p for p in dest.iterdir() if not p.name.startswith(".")]
        readme_path = dest / "README.md"
        ours = readme_path.is_file() and SYNTH_MARKER in readme_path.read_text(errors="replace")
        if entries and not ours:
            raise InputError(
                "folder holds files not written by sandcal synth; refusing to replace it "
                "(use --force, or choose another folder)",
                file=dest,
            )
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        from ..progress import progress

        for s in progress(list(sessions), desc="writing sessions", unit="session"):
            write_session(tmp / s.name, s.meta, s.steps, s.readings)
        (tmp / "README.md").write_text(readme)
        old = None
        if dest.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old.", dir=dest.parent))
            old.rmdir()
            dest.rename(old)
        tmp.rename(dest)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest
