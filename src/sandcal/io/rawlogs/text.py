"""Checks and formats shared by the readers of the three session files."""

from __future__ import annotations

import io

from ...errors import InputError
from .records import UTF8_BOM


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


def _num(x: float) -> str:
    x = float(x)
    return str(int(x)) if x.is_integer() else repr(x)
