"""``session.toml``: what the operator wrote about one session."""

from __future__ import annotations

import datetime as _dt
import math
import re
import tomllib

from ...errors import InputError
from .records import (
    DEFAULT_PRESSURE_RESOLUTION,
    DEFAULT_RPM_MAX,
    DEFAULT_RPM_RESOLUTION,
    SessionMeta,
)
from .text import _num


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
