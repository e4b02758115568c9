"""``tachometer.csv``: the photo tachometer's memory export, one row per reading.

This parser is the hot path of ``sandcal ingest``: it uses the C engine of
:func:`pandas.read_csv` and validates with vectorised numpy. Only when the fast
path fails does a slower path look for the first bad line, so that the message
can name it.
"""

from __future__ import annotations

import datetime as _dt
import io
import re

import numpy as np
import pandas as pd

from ...errors import InputError
from .records import DEFAULT_RPM_MAX, OVERLOAD, TACHOMETER_COLUMNS, Readings
from .text import _check_header, _check_rows, _first_line, _num, _strip_bom, _strip_trailing_blank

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
