"""The HTML kit of the report: the page's CSS and Content-Security-Policy,
escaping, number formatting, tables, figures and sections.

Nothing here knows about a stage; :mod:`sandcal.report.sections` builds the
sections with these pieces.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

#: The page forbids every external resource.
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
  color: #1d2430; background: #fafbfc; line-height: 1.45; }
header { background: #24364d; color: #fff; padding: 1.2em 2em; }
header h1 { margin: 0 0 .2em 0; font-size: 1.6em; }
header p { margin: 0; opacity: .85; }
nav { background: #e9eef4; padding: .5em 2em; font-size: .95em; }
nav a { margin-right: 1.1em; color: #24364d; text-decoration: none; }
main { padding: 0 2em 3em 2em; max-width: 1300px; }
section { margin-top: 2em; }
h2 { border-bottom: 2px solid #24364d; padding-bottom: .15em; }
h3 { margin-bottom: .3em; }
table { border-collapse: collapse; margin: .5em 0 1em 0; font-size: .9em; background: #fff; }
th, td { border: 1px solid #cfd6de; padding: .22em .6em; text-align: right; white-space: nowrap; }
th { background: #eef2f6; }
td.text, th.text { text-align: left; }
td.long { white-space: normal; max-width: 70em; overflow-wrap: anywhere; }
td.bad { background: #fde2e1; font-weight: 600; }
td.na { color: #8a94a0; }
caption { caption-side: top; text-align: left; font-weight: 600; padding: .2em 0; }
figure { display: inline-block; margin: .5em 1em 1em 0; vertical-align: top; background: #fff;
  border: 1px solid #dde3ea; padding: .4em; max-width: 610px; }
figure img { max-width: 100%; height: auto; display: block; }
figcaption { font-size: .88em; color: #44505e; max-width: 640px; }
.missing { background: #fff6d9; border-left: 4px solid #e0a800; padding: .6em 1em; }
.scroll { overflow-x: auto; max-width: 100%; }
.row { display: flex; flex-wrap: wrap; gap: 0 1.6em; align-items: flex-start; }
.note { color: #44505e; font-size: .92em; }
code { background: #eef2f6; padding: 0 .25em; border-radius: 3px; }
dl.kv { display: grid; grid-template-columns: max-content auto; gap: .15em 1.2em; }
dl.kv dt { font-weight: 600; } dl.kv dd { margin: 0; }
"""


def esc(text) -> str:
    """*text* escaped for HTML (quotes too)."""
    return html.escape(str(text), quote=True)


def is_nan(value) -> bool:
    """Whether *value* is ``None`` or a float NaN."""
    try:
        return value is None or (isinstance(value, float | np.floating) and math.isnan(value))
    except TypeError:
        return False


def fmt(value, digits: int = 3) -> str:
    """Format a number for a table cell: ``digits`` significant digits, NaN as a dash."""
    if isinstance(value, np.generic):
        value = value.item()
    if is_nan(value):
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value == 0:
            return "0"
        if value.is_integer() and abs(value) < 1e6:
            return str(int(value))
        mag = abs(value)
        if 1e-3 <= mag < 1e6:
            decimals = max(0, digits - 1 - int(math.floor(math.log10(mag))))
            return f"{value:.{decimals}f}"
        return f"{value:.{digits - 1}e}"
    return str(value)


@dataclass
class Cell:
    """A table cell with an optional CSS class (``bad``, ``text``, ``na``)."""

    text: str
    cls: str = ""


def table(
    header: Sequence[str],
    rows: Iterable[Sequence],
    *,
    caption: str | None = None,
    digits: int = 3,
) -> str:
    """An HTML table; numbers are formatted with :func:`fmt`, strings are escaped."""
    out = ["<table>"]
    if caption:
        out.append(f"<caption>{esc(caption)}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr></thead>")
    out.append("<tbody>")
    for row in rows:
        cells = []
        for v in row:
            if isinstance(v, Cell):
                cls = f' class="{v.cls}"' if v.cls else ""
                cells.append(f"<td{cls}>{esc(v.text)}</td>")
            elif isinstance(v, str):
                cls = "text long" if len(v) > 60 else "text"
                cells.append(f'<td class="{cls}">{esc(v)}</td>')
            else:
                text = fmt(v, digits)
                cls = ' class="na"' if text == "–" else ""
                cells.append(f"<td{cls}>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def missing(text: str, command: str | None = None) -> str:
    """A highlighted notice that a stage or a part of it has not been produced."""
    cmd = f" Run <code>{esc(command)}</code> to make it." if command else ""
    return f'<p class="missing">{esc(text)}{cmd}</p>'


def figure_html(fig, caption: str = "", *, dpi: int = 96) -> str:
    """Embed a figure as a base64 PNG ``<img>`` inside ``<figure>``.

    Parameters
    ----------
    fig : matplotlib.figure.Figure, matplotlib.axes.Axes, bytes or str
        A Matplotlib figure (or an Axes of one), PNG bytes, or an inline SVG string.
    caption : str
        Text under the figure; also the image's ``alt`` text.
    dpi : int
        Resolution of the PNG [dots per inch].
    """
    if isinstance(fig, str):
        body = fig if fig.lstrip().startswith("<svg") else esc(fig)
    else:
        if isinstance(fig, bytes | bytearray):
            png = bytes(fig)
        else:
            figure = getattr(fig, "figure", fig)  # an Axes hands over its Figure
            buf = io.BytesIO()
            figure.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
            png = buf.getvalue()
        data = base64.b64encode(png).decode("ascii")
        body = f'<img src="data:image/png;base64,{data}" alt="{esc(caption)}">'
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    return f"<figure>{body}{cap}</figure>"


@dataclass
class Section:
    """One section of the page."""

    id: str
    title: str
    parts: list[str] = field(default_factory=list)

    def add(self, *html_parts: str) -> Section:
        self.parts.extend(p for p in html_parts if p)
        return self

    def render(self) -> str:
        return (
            f'<section id="{self.id}">\n<h2>{esc(self.title)}</h2>\n'
            + "\n".join(self.parts)
            + "\n</section>"
        )


#: Figures handed to :func:`build_report`: section id -> list of (figure, caption).
Figures = Mapping[str, Sequence[tuple[object, str]]]


def figures_for(figures: Figures | None, key: str) -> list[str]:
    """The figures of section *key* as HTML."""
    if not figures:
        return []
    return [figure_html(f, cap) for f, cap in figures.get(key, ())]


def coord_text(value) -> str:
    """A coordinate value as written in the lab sheet (``11.25``, ``2.5``, ``700``)."""
    value = value.item() if isinstance(value, np.generic) else value
    if isinstance(value, float):
        return "–" if math.isnan(value) else f"{value:g}"
    return str(value)


def isodate(value) -> str:
    """A datetime64 as its ISO date, NaT as a dash."""
    if isinstance(value, np.datetime64):
        if np.isnat(value):
            return "–"
        return str(np.datetime_as_string(value, unit="D"))
    return str(value)


def pm(value, se) -> str:
    """``value ± se`` (the se to 2 digits); a dash for NaN."""
    if is_nan(value):
        return "–"
    return f"{fmt(value)} ± {fmt(se, 2)}" if not is_nan(se) else fmt(value)


def json_attr(ds, key, default=None):
    """Attribute *key* of *ds*, decoded from JSON where it is JSON."""
    v = ds.attrs.get(key)
    if v is None:
        return default
    if isinstance(v, str):
        try:
            return json.loads(v)
        except ValueError:
            return v
    return v


def r1(v: float) -> float:
    """rpm to one decimal (a difference of 1e-5 rpm reads as 0)."""
    return v if math.isnan(v) else round(v, 1) + 0.0


def num(ds, name, **sel) -> float:
    """``float(ds[name].sel(sel))``, NaN where *ds* has no *name*."""
    if name not in ds:
        return math.nan
    return float(ds[name].sel(sel)) if sel else float(ds[name])
