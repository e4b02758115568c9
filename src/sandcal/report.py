"""The HTML report: one self-contained page over whatever stages have run.

:func:`build_report` is pure: it takes the stage Datasets (any of them may be
``None``), figures already drawn, and provenance mappings, and returns the page
as a string. Nothing here reads or writes files; :mod:`sandcal.io.report` does.
:func:`make_figures` draws the figures with the plot functions of the stages
(:mod:`sandcal.plot`, :mod:`sandcal.plot_calibration`).

The page embeds every figure as a base64 PNG ``data:`` URI and carries its own
CSS, so it opens from a USB stick or an e-mail attachment with no network. A
``Content-Security-Policy`` meta tag forbids any external resource, so a page
that renders correctly is self-contained by construction.

Sections, in order: campaign summary, trendlines per moisture, R² table,
initial-state baselines, Table 4-style rpm at a fixed pressure, calibration
mappings, model vs experiment, simulation runs, provenance. A stage that has
not run is named in its section, with the command that makes it.
"""

from __future__ import annotations

import base64
import contextlib
import datetime as _dt
import html
import io
import json
import logging
import math
import platform
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

#: The pressure of the report's Table 4 [kPa].
TABLE4_PRESSURE = 700.0
#: The report's lowest accepted R² (used when the trendlines do not say).
DEFAULT_R2_MIN = 0.915

_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"

_CSS = """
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


# ---------------------------------------------------------------------------
# small HTML helpers
# ---------------------------------------------------------------------------


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _is_nan(value) -> bool:
    try:
        return value is None or (isinstance(value, float | np.floating) and math.isnan(value))
    except TypeError:
        return False


def fmt(value, digits: int = 3) -> str:
    """Format a number for a table cell: ``digits`` significant digits, NaN as a dash."""
    if isinstance(value, np.generic):
        value = value.item()
    if _is_nan(value):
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
        out.append(f"<caption>{_e(caption)}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr></thead>")
    out.append("<tbody>")
    for row in rows:
        cells = []
        for v in row:
            if isinstance(v, Cell):
                cls = f' class="{v.cls}"' if v.cls else ""
                cells.append(f"<td{cls}>{_e(v.text)}</td>")
            elif isinstance(v, str):
                cls = "text long" if len(v) > 60 else "text"
                cells.append(f'<td class="{cls}">{_e(v)}</td>')
            else:
                text = fmt(v, digits)
                cls = ' class="na"' if text == "–" else ""
                cells.append(f"<td{cls}>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def missing(text: str, command: str | None = None) -> str:
    """A highlighted notice that a stage or a part of it has not been produced."""
    cmd = f" Run <code>{_e(command)}</code> to make it." if command else ""
    return f'<p class="missing">{_e(text)}{cmd}</p>'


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
        body = fig if fig.lstrip().startswith("<svg") else _e(fig)
    else:
        if isinstance(fig, bytes | bytearray):
            png = bytes(fig)
        else:
            figure = getattr(fig, "figure", fig)  # an Axes hands over its Figure
            buf = io.BytesIO()
            figure.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
            png = buf.getvalue()
        data = base64.b64encode(png).decode("ascii")
        body = f'<img src="data:image/png;base64,{data}" alt="{_e(caption)}">'
    cap = f"<figcaption>{_e(caption)}</figcaption>" if caption else ""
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
            f'<section id="{self.id}">\n<h2>{_e(self.title)}</h2>\n'
            + "\n".join(self.parts)
            + "\n</section>"
        )


#: Figures handed to :func:`build_report`: section id -> list of (figure, caption).
Figures = Mapping[str, Sequence[tuple[object, str]]]


def _figs(figures: Figures | None, key: str) -> list[str]:
    if not figures:
        return []
    return [figure_html(f, cap) for f, cap in figures.get(key, ())]


def _coord_text(value) -> str:
    """A coordinate value as written in the lab sheet (``11.25``, ``2.5``, ``700``)."""
    value = value.item() if isinstance(value, np.generic) else value
    if isinstance(value, float):
        return "–" if math.isnan(value) else f"{value:g}"
    return str(value)


def _isodate(value) -> str:
    if isinstance(value, np.datetime64):
        if np.isnat(value):
            return "–"
        return str(np.datetime_as_string(value, unit="D"))
    return str(value)


# ---------------------------------------------------------------------------
# sections
# ---------------------------------------------------------------------------


def is_reconstructed(ex) -> bool:
    """Whether the sessions of *ex* declare themselves reconstructed (``sandcal synth``).

    Looks for the word in the per-session text variables (operator, material,
    notes) and in the attributes.
    """
    texts = [json.dumps({k: str(v) for k, v in ex.attrs.items()})]
    for var in ex.data_vars.values():
        if var.dtype.kind in "USO" and set(var.dims) <= {"moisture", "run"}:
            texts.extend(str(v) for v in np.asarray(var.values).ravel())
    return any("reconstructed" in t.lower() for t in texts)


def _summary_section(ex) -> Section:
    sec = Section("summary", "Campaign summary")
    if ex is None:
        return sec.add(missing("No experiments dataset yet.", "sandcal ingest raw/"))
    rpm = ex["rpm"]
    n_cells = int(rpm.size)
    n_read = int(rpm.notnull().sum())
    n_zero = int((rpm == 0).sum())
    steps = rpm.notnull().any("repeat")
    n_steps = int(steps.sum())
    per_step = rpm.notnull().sum("repeat").values[steps.values]
    counts, freq = np.unique(per_step, return_counts=True)
    repeats = ", ".join(f"{int(c)} readings: {int(f)}" for c, f in zip(counts, freq, strict=True))
    sessions = int(ex["rpm"].notnull().any(("mass", "pressure", "repeat")).sum())
    if is_reconstructed(ex):
        sec.add(
            '<p class="missing"><b>Reconstructed campaign, not measured data.</b> These lab '
            "logs were reconstructed by <code>sandcal synth</code> from the study's published "
            "tables (<code>labdata/</code>); the sessions say so themselves. Your own lab logs "
            "go through exactly the same pipeline.</p>"
        )
    facts = [
        ("sessions (moisture × run)", sessions),
        ("moisture contents [%]", ", ".join(_coord_text(v) for v in ex["moisture"].values)),
        ("runs", ", ".join(_coord_text(v) for v in ex["run"].values)),
        (
            "added masses [kg]",
            f"{ex.sizes['mass']} values, {fmt(float(ex['mass'].min()))}–"
            f"{fmt(float(ex['mass'].max()))}",
        ),
        (
            "gauge pressures [kPa]",
            f"{ex.sizes['pressure']} values, {fmt(float(ex['pressure'].min()))}–"
            f"{fmt(float(ex['pressure'].max()))}",
        ),
        ("readings", f"{n_read} of {n_cells} cells (the rest: not read, or OL)"),
        ("readings of 0 rpm (stalled)", n_zero),
        ("steps (moisture, mass, pressure, run) with readings", n_steps),
        ("steps by number of readings (repeats)", repeats or "–"),
    ]
    sec.add(
        '<dl class="kv">' + "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in facts) + "</dl>"
    )
    # per session
    rows = []
    for m in ex["moisture"].values:
        for r in ex["run"].values:
            sel = ex.sel(moisture=m, run=r)
            got = int(sel["rpm"].notnull().sum())
            if got == 0:
                continue
            masses = sel["mass"].values[sel["rpm"].notnull().any(("pressure", "repeat")).values]
            row = [_coord_text(m), _coord_text(r)]
            row.append(_isodate(sel["session_date"].values) if "session_date" in sel else "–")
            row.append(
                float(sel["ambient_temperature"]) if "ambient_temperature" in sel else math.nan
            )
            row.append(float(sel["pressure_error"]) if "pressure_error" in sel else math.nan)
            row.append(f"{_coord_text(float(masses.min()))}–{_coord_text(float(masses.max()))}")
            row.append(got)
            row.append(str(sel["source_folder"].values) if "source_folder" in sel else "–")
            rows.append(row)
    sec.add(
        table(
            [
                "moisture [%]",
                "run",
                "date",
                "ambient [°C]",
                "pressure error ± [kPa]",
                "masses [kg]",
                "readings",
                "raw folder",
            ],
            rows,
            caption="Sessions",
        )
    )
    return sec


def _r2_min(tr) -> float:
    for key in ("r2_min", "r2_threshold"):
        if key in tr.attrs:
            try:
                return float(tr.attrs[key])
            except (TypeError, ValueError):
                pass
    return DEFAULT_R2_MIN


_STATUS_SHORT = {1: "too few points", 2: "free rotation", 3: "stalled", 4: "no data"}


def _status_text(tr, key) -> str:
    if "line_status" not in tr:
        return "–"
    code = int(tr["line_status"].sel(key))
    return _STATUS_SHORT.get(code, "–")


def _r2_section(tr) -> Section:
    sec = Section("r2", "R² of the trendlines")
    if tr is None:
        return sec.add(missing("No trendlines yet.", "sandcal fit"))
    r2 = tr["r2"]
    r2_min = _r2_min(tr)
    runs = [v.item() for v in tr["run"].values]
    sec.add(
        f'<p class="note">R² of each OLS line, rpm against gauge pressure, per moisture, '
        f"added mass and run. Cells below {fmt(r2_min)} (the acceptance threshold, the "
        "study's lowest accepted R²) are highlighted. Where no line was fitted the cell "
        "says why: the paddle turned freely (back on the initial-state line), the sand "
        "stalled it at every pressure, or too few steps were in contact.</p>"
    )
    n_bad = 0
    low = []
    tables = []
    for m in tr["moisture"].values:
        rows = []
        for mass in tr["mass"].values:
            cells = []
            for r in runs:
                key = {"moisture": m, "mass": mass, "run": r}
                v = float(r2.sel(key))
                if math.isnan(v):
                    cells.append(Cell(_status_text(tr, key), "na"))
                elif v < r2_min:
                    n_bad += 1
                    low.append(f"{fmt(m)} %, {fmt(mass)} kg, run {r}: R² = {v:.3f}")
                    cells.append(Cell(f"{v:.3f}", "bad"))
                else:
                    cells.append(Cell(f"{v:.3f}"))
            if all(c.text in ("–", "no data") for c in cells):
                continue
            rows.append([_coord_text(mass), *cells])
        if rows:
            tables.append(
                table(
                    ["mass [kg]", *[f"run {r}" for r in runs]],
                    rows,
                    caption=f"{_coord_text(m)} % moisture",
                )
            )
    sec.add('<div class="row">' + "\n".join(tables) + "</div>")
    head = f"<p><b>{n_bad}</b> line(s) below R² = {fmt(r2_min)}"
    head += (": " + "; ".join(_e(x) for x in low) + ".</p>") if low else ".</p>"
    sec.parts.insert(1, head)
    return sec


def _pm(value, se) -> str:
    if _is_nan(value):
        return "–"
    return f"{fmt(value)} ± {fmt(se, 2)}" if not _is_nan(se) else fmt(value)


def _trendline_section(tr, figures) -> Section:
    sec = Section("trendlines", "Trendlines per moisture content")
    if tr is None:
        return sec.add(missing("No trendlines yet.", "sandcal fit"))
    sec.add(
        '<p class="note">Each line is rpm = intercept + slope · pressure, fitted to all the '
        "repeats of the steps where the paddle is in contact with the sand (ordinary least "
        "squares), per moisture content, added mass and run. Stalled steps (0 rpm) and "
        "free rotation (back on the day's initial-state line) are marked and left out of "
        "the fit. The corrected figures move every run onto the pooled initial state.</p>"
    )
    figs = _figs(figures, "trendlines")
    sec.add(*figs) if figs else sec.add('<p class="note">No trendline figures were drawn.</p>')
    has = {n: n in tr for n in ("slope_se", "intercept_se", "odr_slope", "n_steps")}
    rows = []
    for m in tr["moisture"].values:
        for mass in tr["mass"].values:
            for r in tr["run"].values:
                key = {"moisture": m, "mass": mass, "run": r}
                sl = float(tr["slope"].sel(key))
                if math.isnan(sl):
                    continue
                g = {n: float(tr[n].sel(key)) if has[n] else math.nan for n in has}
                rows.append(
                    [
                        _coord_text(m),
                        _coord_text(mass),
                        _coord_text(r),
                        _pm(sl, g["slope_se"]),
                        _pm(float(tr["intercept"].sel(key)), g["intercept_se"]),
                        float(tr["r2"].sel(key)),
                        g["odr_slope"],
                        g["n_steps"],
                    ]
                )
    sec.add(
        "<details><summary>All fitted lines (OLS, with the errors-in-variables slope)"
        "</summary>"
        + table(
            [
                "moisture [%]",
                "mass [kg]",
                "run",
                "slope ± se [rpm/kPa]",
                "intercept ± se [rpm]",
                "R²",
                "York slope [rpm/kPa]",
                "steps",
            ],
            rows,
        )
        + "</details>"
    )
    return sec


def _baseline_section(tr, targets, figures) -> Section:
    sec = Section("baselines", "Initial-state baselines")
    if tr is None:
        return sec.add(missing("No trendlines yet.", "sandcal fit"))
    sec.add(
        '<p class="note">The mass-0 line of each run is that day\'s initial state: the motor '
        "turning the paddle with no sand. It differs from day to day, so every run's rpm is "
        "corrected to the reference initial state (the mean of the valid mass-0 lines): "
        "rpm − baseline<sub>run</sub>(p) + baseline<sub>ref</sub>(p).</p>"
    )
    sec.add(*_figs(figures, "baselines"))
    if "baseline_intercept" not in tr:
        return sec.add(missing("These trendlines carry no initial-state lines."))
    pts = [v.item() for v in targets["point"].values] if targets is not None else []
    rows = []
    for m in tr["moisture"].values:
        for r in tr["run"].values:
            key = {"moisture": m, "run": r}
            a = float(tr["baseline_intercept"].sel(key))
            if math.isnan(a):
                continue
            row = [_coord_text(m), _coord_text(r)]
            row.append(
                _isodate(tr["session_date"].sel(key).values) if "session_date" in tr else "–"
            )
            row.append(_pm(a, float(tr["baseline_intercept_se"].sel(key))))
            row.append(
                _pm(float(tr["baseline_slope"].sel(key)), float(tr["baseline_slope_se"].sel(key)))
            )
            if targets is not None:
                row += [float(targets["baseline_rpm"].sel(moisture=m, run=r, point=p)) for p in pts]
            row.append(bool(tr["baseline_valid"].sel(key)) if "baseline_valid" in tr else "–")
            rows.append(row)
    if "baseline_ref_intercept" in tr:
        ref = ["reference", "pooled", "–"]
        ref.append(_pm(float(tr["baseline_ref_intercept"]), float(tr["baseline_ref_intercept_se"])))
        ref.append(_pm(float(tr["baseline_ref_slope"]), float(tr["baseline_ref_slope_se"])))
        if targets is not None:
            ref += [float(targets["baseline_ref_rpm"].sel(point=p)) for p in pts]
        ref.append("–")
        rows.append(ref)
    sec.add(
        table(
            [
                "moisture [%]",
                "run",
                "date",
                "intercept ± se [rpm]",
                "slope ± se [rpm/kPa]",
                *[f"rpm at {fmt(p)} kPa" for p in pts],
                "in reference",
            ],
            rows,
            caption="Initial-state (mass 0) line per session, and the reference",
        )
    )
    if "baseline_range_rpm" in tr and tr["baseline_range_rpm"].notnull().any():
        rng = tr["baseline_range_rpm"].dropna("pressure")
        pmax = float(rng["pressure"].max())
        top = float(rng.sel(pressure=pmax))
        spread = f"{fmt(top)} rpm (largest − smallest) at {fmt(pmax)} kPa"
        if "baseline_spread_rpm" in tr:
            sd = float(tr["baseline_spread_rpm"].sel(pressure=pmax))
            spread += f"; standard deviation {fmt(sd)} rpm"
        sec.add(f"<p>Spread of the initial states over runs and moistures: {_e(spread)}.</p>")
    return sec


def _rpm_at(trendlines, pressure):
    if trendlines is None:
        return None
    try:
        from .fit import rpm_at
    except ImportError:  # fit stage not installed
        return None
    try:
        return rpm_at(trendlines, pressure)
    except Exception as exc:  # noqa: BLE001 - the page still shows what it can
        log.warning("could not evaluate the trendlines at %s kPa: %s", pressure, exc)
        return None


def _mass_by_moisture(da, moist, digits=0) -> list[list]:
    rows = []
    for mass in da["mass"].values:
        vals = [float(da.sel(moisture=m, mass=mass)) for m in moist]
        if all(math.isnan(v) for v in vals):
            continue
        rows.append([_coord_text(mass), *[v if math.isnan(v) else round(v, digits) for v in vals]])
    return rows


def _published_table4(df) -> str:
    """The study's own Table 4 (``labdata/table4_rpm_700kPa.csv``) for comparison."""
    moist = sorted({float(m) for m in df["moisture_percent"]})
    rows = {}
    for rec in df.itertuples(index=False):
        lo, hi = float(rec.mass_from_kg), float(rec.mass_to_kg)
        key = (lo, hi)
        label = _coord_text(lo) if lo == hi else f"{_coord_text(lo)}–{_coord_text(hi)}"
        rows.setdefault(key, [label, *[math.nan] * len(moist)])
        rows[key][1 + moist.index(float(rec.moisture_percent))] = float(rec.rpm)
    return table(
        ["mass [kg]", *[f"{fmt(m)} % moisture" for m in moist]],
        [rows[k] for k in sorted(rows)],
        caption="The study's published Table 4 (labdata/), for comparison",
    )


def _table4_section(
    tab, targets, pressure: float, figures, tr_present: bool = True, published=None
) -> Section:
    sec = Section("table4", f"rpm at {fmt(pressure)} kPa (Table 4 of the study)")
    if tab is None:
        if tr_present:
            return sec.add(missing("The trendlines could not be evaluated at this pressure."))
        return sec.add(missing("No trendlines yet.", "sandcal fit"))
    moist = [v.item() for v in tab["moisture"].values]
    sec.add(
        '<p class="note">Trendline rpm at this gauge pressure per added mass and moisture '
        "content, as read (not baseline-corrected), the mean over the runs, laid out like the "
        "study's Table 4. 0: stalled. Free rotation takes the day's initial-state line. A "
        "dash: no value (never tested at that mass, or no valid line).</p>",
    )
    ours = table(
        ["mass [kg]", *[f"{fmt(m)} % moisture" for m in moist]],
        _mass_by_moisture(tab["pooled_rpm"], moist),
        caption="sandcal, from the trendlines",
    )
    if published is not None and len(published):
        sec.add(f'<div class="row">{ours}\n{_published_table4(published)}</div>')
        sec.add(
            '<p class="note">The bundled campaign in raw/ was reconstructed from the '
            "study's tables, so here the two agree by construction where the reconstruction "
            "follows the study; with your own lab logs they are independent.</p>"
        )
    else:
        sec.add(ours)
    sec.add(*_figs(figures, "table4"))
    if targets is not None and "pooled_rpm" in targets and pressure in targets["point"].values:
        corr = targets["pooled_rpm"].sel(point=pressure)
        sec.add(
            "<details><summary>Baseline-corrected (the calibration targets at this pressure)"
            "</summary>"
            + table(
                ["mass [kg]", *[f"{fmt(m)} % moisture" for m in moist]],
                _mass_by_moisture(corr, moist),
            )
            + "</details>"
        )
    return sec


def _provenance_section(datasets: Mapping, inputs: Mapping | None, versions: Mapping) -> Section:
    sec = Section("provenance", "Provenance")
    if inputs:
        sec.add(
            table(
                ["file", "sha256"],
                [[str(k), str(v)] for k, v in inputs.items()],
                caption="Processed files this page was built from",
            )
        )
    for label, ds in datasets.items():
        if ds is None:
            continue
        attrs = dict(ds.attrs)
        checksums = {k: attrs.pop(k) for k in list(attrs) if k.endswith("source_sha256")}
        rows = [[k, str(v)] for k, v in attrs.items() if not isinstance(v, np.ndarray)]
        if rows:
            sec.add(table(["attribute", "value"], rows, caption=f"{label}: attributes"))
        for key, sources in checksums.items():
            what = "" if key == "source_sha256" else f" ({key.removesuffix('_source_sha256')})"
            try:
                src = json.loads(sources) if isinstance(sources, str) else dict(sources)
            except (ValueError, TypeError):
                src = {"(unparsed)": str(sources)}
            sec.add(
                "<details><summary>"
                + _e(f"{label}: sha256 of its {len(src)} source files{what}")
                + "</summary>"
                + table(["file", "sha256"], [[str(k), str(v)] for k, v in src.items()])
                + "</details>"
            )
    sec.add(
        table(
            ["software", "version"],
            [[str(k), str(v)] for k, v in versions.items()],
            caption="Software that built this page",
        )
    )
    return sec


def environment_versions() -> dict[str, str]:
    """Versions of sandcal, Python and the libraries the pipeline uses.

    Read from the installed package metadata, so LAMMPS is not imported.
    """
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("sandcal", "numpy", "scipy", "xarray", "statsmodels", "matplotlib", "lammps"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


# ---------------------------------------------------------------------------
# the page
# ---------------------------------------------------------------------------


def _targets(trendlines, points: Sequence[float]):
    """``sandcal.fit.calibration_targets`` at *points*, or ``None`` where unavailable."""
    if trendlines is None:
        return None
    try:
        from .fit import calibration_targets
    except ImportError:  # fit stage not installed
        return None
    try:
        return calibration_targets(trendlines, list(points))
    except Exception as exc:  # noqa: BLE001 - the page still shows what it can
        log.warning("could not evaluate the trendlines at %s kPa: %s", points, exc)
        return None


def build_report(
    experiments=None,
    trendlines=None,
    calibration=None,
    *,
    figures: Figures | None = None,
    inputs: Mapping[str, str] | None = None,
    versions: Mapping[str, str] | None = None,
    created: str | None = None,
    table4_pressure: float = TABLE4_PRESSURE,
    baseline_points: Sequence[float] = (300.0, 400.0, 500.0, 700.0),
    published_table4=None,
) -> str:
    """Build the report page.

    Parameters
    ----------
    experiments, trendlines, calibration : xarray.Dataset or None
        ``processed/experiments.nc``, ``trendlines.nc`` and ``calibration.nc``;
        a stage that has not run is ``None`` and its sections say so.
    figures : mapping, optional
        Section id -> list of ``(figure, caption)``; see :func:`make_figures`.
    inputs : mapping, optional
        Processed file name -> sha256, listed under provenance.
    versions : mapping, optional
        Software -> version; default :func:`environment_versions`.
    created : str, optional
        Timestamp printed in the header (ISO 8601); default now, UTC.
    table4_pressure : float
        Gauge pressure of the Table 4-style table [kPa].
    baseline_points : sequence of float
        Pressures at which the initial states are tabulated [kPa].
    published_table4 : pandas.DataFrame, optional
        The study's Table 4 (columns ``mass_from_kg``, ``mass_to_kg``,
        ``moisture_percent``, ``rpm``), shown beside sandcal's at 700 kPa.

    Returns
    -------
    str
        The whole HTML document.
    """
    if created is None:
        created = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
    if versions is None:
        versions = environment_versions()
    points = sorted({float(p) for p in (*baseline_points, table4_pressure)})
    targets = _targets(trendlines, points)

    sections = [
        _summary_section(experiments),
        _trendline_section(trendlines, figures),
        _r2_section(trendlines),
        _baseline_section(trendlines, targets, figures),
        _table4_section(
            _rpm_at(trendlines, float(table4_pressure)),
            targets,
            float(table4_pressure),
            figures,
            trendlines is not None,
            published_table4 if float(table4_pressure) == TABLE4_PRESSURE else None,
        ),
    ]
    sections.extend(_calibration_sections(calibration, figures))
    sections.append(
        _provenance_section(
            {
                "experiments.nc": experiments,
                "trendlines.nc": trendlines,
                "calibration.nc": calibration,
            },
            inputs,
            versions,
        )
    )
    stages = [
        n
        for n, d in (
            ("ingest", experiments),
            ("fit", trendlines),
            ("calibrate", calibration),
        )
        if d is not None
    ]
    nav = "".join(f'<a href="#{s.id}">{_e(s.title)}</a>' for s in sections)
    body = "\n".join(s.render() for s in sections)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{_CSP}">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>sandcal report</title>
<style>{_CSS}</style>
</head>
<body>
<header><h1>sandcal report</h1>
<p>Stages present: {_e(", ".join(stages) or "none")} · built {_e(created)} ·
sandcal {_e(versions.get("sandcal", "?"))}</p></header>
<nav>{nav}</nav>
<main>
{body}
</main>
</body>
</html>
"""


def _json_attr(ds, key, default=None):
    v = ds.attrs.get(key)
    if v is None:
        return default
    if isinstance(v, str):
        try:
            return json.loads(v)
        except ValueError:
            return v
    return v


def _r1(v: float) -> float:
    """rpm to one decimal (a difference of 1e-5 rpm reads as 0)."""
    return v if math.isnan(v) else round(v, 1) + 0.0


def _f(ds, name, **sel) -> float:
    if name not in ds:
        return math.nan
    return float(ds[name].sel(sel)) if sel else float(ds[name])


def _mapping_table(cal, name: str, best: str | None, x_label: str) -> str:
    dim = f"{name}_model"
    if f"{name}_fit_coef" not in cal:
        return ""
    coefs = [str(c) for c in cal["coef"].values] if "coef" in cal.coords else []
    rows = []
    for model in cal[dim].values:
        c = cal[f"{name}_fit_coef"].sel({dim: model}).values
        se = cal[f"{name}_fit_coef_se"].sel({dim: model}).values
        formula = str(cal[f"{name}_fit_formula"].sel({dim: model}).values)
        cells = [_pm(float(a), float(b)) for a, b in zip(c, se, strict=True)]
        rows.append(
            [
                str(model) + (" (best)" if str(model) == best else ""),
                formula,
                *cells,
                float(cal[f"{name}_fit_aic"].sel({dim: model})),
            ]
        )
    return table(
        ["model", f"formula (x: {x_label})", *coefs, "AIC"],
        rows,
        caption=f"Fitted mappings of {name.replace('_', ' ')}, compared by AIC",
    )


def _calibration_sections(cal, figures) -> list[Section]:
    mapping = Section("mappings", "Calibration mappings")
    mve = Section("model-vs-experiment", "Model vs experiment")
    runs = Section("simulations", "Simulation runs")
    if cal is None:
        note = missing(
            "Calibration has not been run yet.", "sandcal calibrate --points 300,400,500"
        )
        return [mapping.add(note), mve.add(note), runs.add(note)]
    ident = _json_attr(cal, "simulator_identity", {})
    sim_name = ident.get("simulator", "?") if isinstance(ident, dict) else str(ident)
    if "standin" in str(sim_name):
        warn = (
            '<p class="missing">These numbers come from the analytic stand-in simulator '
            "(<code>sandcal.standin</code>), a demonstration with a known answer, not the "
            "LAMMPS model of the rig. <code>sandcal calibrate --preset fast</code> calibrates "
            "the DEM model.</p>"
        )
        for s in (mapping, mve, runs):
            s.add(warn)
    best = _json_attr(cal, "best_mapping", {}) or {}
    mapping.add(
        f'<p class="note">Simulator: <code>{_e(sim_name)}</code>'
        + (
            f", preset <code>{_e(ident.get('preset'))}</code>"
            if isinstance(ident, dict) and ident.get("preset")
            else ""
        )
        + ". Stage 1 finds the drive period at each pressure point from the no-sand "
        "initial state; stage 2 the motor stall torque from dry sand; stage 3 the cohesion "
        "energy density (CED) per moisture content. "
        + _e(cal.attrs.get("stage_coupling", ""))
        + "</p>"
    )
    if "point" in cal.coords:
        runs_ = [v.item() for v in cal["run"].values] if "period_run" in cal else []
        rows = []
        for p in cal["point"].values:
            row = [
                _coord_text(p),
                _pm(_f(cal, "period", point=p), _f(cal, "period_se", point=p)),
                _f(cal, "report_period", point=p),
                *[
                    _pm(
                        _f(cal, "period_run", point=p, run=r),
                        _f(cal, "period_run_se", point=p, run=r),
                    )
                    for r in runs_
                ],
                _pm(_f(cal, "t_stall", point=p), _f(cal, "t_stall_se", point=p)),
                _f(cal, "friction_coefficient", point=p),
                _f(cal, "baseline_ref_rpm", point=p),
            ]
            rows.append(row)
        mapping.add(
            table(
                [
                    "point [kPa]",
                    "period ± se [s]",
                    "study's period [s]",
                    *[f"period, run {r} baseline [s]" for r in runs_],
                    "T_stall ± se [N m]",
                    "friction c [N m s]",
                    "no-sand target [rpm]",
                ],
                rows,
                caption="Drive per pressure point (stages 1 and 2)",
                digits=4,
            )
        )
    if "ced" in cal:
        rows = [
            [
                _coord_text(m),
                _pm(_f(cal, "ced", moisture=m), _f(cal, "ced_se", moisture=m)),
                _f(cal, "report_ced", moisture=m),
            ]
            for m in cal["moisture"].values
        ]
        mapping.add(
            table(
                ["moisture [%]", "CED ± se [J/m³]", "study's CED [J/m³]"],
                rows,
                caption="Cohesion energy density per moisture content (stage 3)",
            )
        )
    bound = _json_attr(cal, "at_search_bound", []) or []
    if bound:
        mapping.add(
            '<p class="missing">At the bound of the search, so without a standard error: '
            + _e(", ".join(str(b) for b in bound))
            + ". The model cannot reach the experimental rpm there within the allowed range "
            "(for CED: it cannot slow the sand enough).</p>"
        )
    mapping.add(
        _mapping_table(cal, "period", best.get("period"), "pressure [kPa]"),
        _mapping_table(cal, "t_stall", best.get("t_stall"), "pressure [kPa]"),
        _mapping_table(cal, "ced", best.get("ced"), "moisture [%]"),
    )
    mapping.add(
        '<p class="note">The study\'s values are printed for comparison, not as targets: '
        "its model drove the paddle with a prescribed rotation (LIGGGHTS fix move), sandcal's "
        "with a torque curve T_stall·(1 − ω/ω₀) in LAMMPS, so the numbers need not agree.</p>"
    )
    mapping.add(*_figs(figures, "mappings"))

    # --- model vs experiment
    rms, mx = cal.attrs.get("rms_difference"), cal.attrs.get("max_abs_difference")
    if rms is not None:
        mve.add(
            f"<p>Model − experiment over {_e(cal.attrs.get('n_points', '?'))} points: "
            f"RMS <b>{fmt(float(rms))} rpm</b>, max |difference| <b>{fmt(float(mx))} rpm</b> "
            f"(the study: RMS {fmt(float(cal.attrs.get('report_rms_difference', math.nan)))}"
            f" rpm, max {fmt(float(cal.attrs.get('report_max_abs_difference', math.nan)))}"
            " rpm).</p>"
        )
    mve.add(
        '<p class="note">Experiment: baseline-corrected trendline rpm pooled over the runs, '
        "± its standard error; model: simulated steady rpm at the calibrated parameters. "
        "Laid out like the study's Tables 5–7.</p>"
    )
    if "experiment_rpm" in cal:
        for m in cal["moisture"].values:
            sel = cal.sel(moisture=m)
            masses = [
                k
                for k in cal["mass"].values
                if bool(sel["experiment_rpm"].sel(mass=k).notnull().any())
            ]
            if not masses:
                continue
            rows = []
            for p in cal["point"].values:
                s = sel.sel(point=p)
                per = _f(cal, "period", point=p)
                head = f"{fmt(float(p))} kPa (period {fmt(per)} s)"
                rows.append(
                    [head, "model [rpm]", *[_r1(_f(s, "model_rpm", mass=k)) for k in masses]]
                )
                rows.append(
                    [
                        "",
                        "experiment [rpm]",
                        *[
                            _pm(_f(s, "experiment_rpm", mass=k), _f(s, "experiment_rpm_se", mass=k))
                            for k in masses
                        ],
                    ]
                )
                rows.append(
                    ["", "difference [rpm]", *[_r1(_f(s, "difference", mass=k)) for k in masses]]
                )
            mve.add(
                table(
                    ["point", "", *[f"{_coord_text(float(k))} kg" for k in masses]],
                    rows,
                    caption=f"{fmt(float(m))} % moisture (CED {fmt(_f(cal, 'ced', moisture=m))}"
                    " J/m³)",
                )
            )
    mve.add(*_figs(figures, "model-vs-experiment"))

    # --- simulation runs
    if "sim" in cal.dims:
        n = cal.sizes["sim"]
        status = [str(v) for v in cal["sim_status"].values] if "sim_status" in cal else []
        n_failed = sum(s != "ok" for s in status)
        runs.add(
            f"<p>{n} simulations used: {_e(cal.attrs.get('n_simulations_new', '?'))} run by "
            f"this calibration, {_e(cal.attrs.get('n_simulations_cached', '?'))} from the run "
            f"cache; {n_failed} failed. Simulation wall time "
            f"{fmt(float(cal.attrs.get('simulation_wall_s', math.nan)))} s; DEM noise "
            f"{fmt(float(cal.attrs.get('dem_noise_rpm', math.nan)))} rpm (seed replicates), "
            f"solver tolerance {fmt(float(cal.attrs.get('tolerance_rpm', math.nan)))} rpm.</p>"
        )
        cols = [
            ("sim_stage", "stage"),
            ("sim_mass", "mass [kg]"),
            ("sim_ced", "CED [J/m³]"),
            ("sim_period", "period [s]"),
            ("sim_t_stall", "T_stall [N m]"),
            ("sim_seed", "seed"),
            ("sim_dt_scale", "dt ×"),
            ("sim_rpm", "rpm"),
            ("sim_rpm_se", "rpm se"),
            ("sim_sand_torque", "sand torque [N m]"),
            ("sim_steady", "steady"),
            ("sim_status", "status"),
            ("sim_cached", "cached"),
            ("sim_reason", "reason"),
            ("sim_key", "cache key"),
        ]
        cols = [(v, h) for v, h in cols if v in cal]
        rows = []
        for i in range(n):
            row = [i]
            for v, _ in cols:
                x = cal[v].values[i]
                if v == "sim_key":
                    x = str(x)[:12]
                elif v in ("sim_steady", "sim_cached"):
                    x = bool(x)
                elif isinstance(x, np.generic):
                    x = x.item()
                if v in ("sim_rpm", "sim_rpm_se") and isinstance(x, float):
                    x = _r1(x)
                elif v == "sim_mass" and isinstance(x, float):
                    x = Cell(_coord_text(x))
                elif v == "sim_sand_torque" and isinstance(x, float) and not math.isnan(x):
                    x = round(x, 4) + 0.0
                if isinstance(x, str) and v != "sim_key" and not x:
                    x = "–"
                row.append(x)
            if "sim_status" in cal and str(cal["sim_status"].values[i]) != "ok":
                row = [Cell(c.text if isinstance(c, Cell) else fmt(c), "bad") for c in row]
            rows.append(row)
        runs.add(
            '<div class="scroll">' + table(["#", *[h for _, h in cols]], rows, digits=4) + "</div>"
        )
    runs.add(*_figs(figures, "simulations"))
    return [mapping, mve, runs]


def _draw(jobs, key, caption, fn, *args, **kw):
    """Plan one figure: ``fn(*args, **kw)`` drawn later by :func:`_run_jobs`."""
    jobs.append((key, caption, fn, args, kw))


def _run_jobs(jobs, *, as_png: bool, dpi: int = 96) -> dict[str, list]:
    """Draw the planned figures (with a progress bar); a figure that fails is
    logged and left out, so one broken figure cannot sink the page."""
    import matplotlib.pyplot as plt

    from .progress import progress

    out: dict[str, list] = {}
    for key, caption, fn, args, kw in progress(jobs, desc="figures", unit="fig"):
        try:
            ax = fn(*args, **kw)
        except Exception as exc:  # noqa: BLE001
            log.warning("figure '%s' not drawn: %s", caption, exc)
            continue
        fig = getattr(ax, "figure", ax)
        with contextlib.suppress(Exception):
            fig.tight_layout()
        if as_png:
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
            plt.close(fig)
            fig = buf.getvalue()
        out.setdefault(key, []).append((fig, caption))
    return out


def make_figures(
    experiments=None,
    trendlines=None,
    calibration=None,
    *,
    table4_pressure: float = TABLE4_PRESSURE,
    as_png: bool = True,
) -> dict[str, list]:
    """Draw the report's figures with the stages' plot functions.

    Parameters
    ----------
    experiments, trendlines, calibration : xarray.Dataset or None
        The stage outputs; a stage that is ``None`` contributes nothing.
    table4_pressure : float
        Pressure of the rpm-vs-moisture figure [kPa].
    as_png : bool
        Return each figure as PNG bytes (and close it), else the open
        :class:`matplotlib.figure.Figure`.

    Returns
    -------
    dict
        Section id -> list of ``(figure, caption)``.
    """
    out: list = []
    if trendlines is not None:
        from . import plot

        for m in trendlines["moisture"].values:
            mt = fmt(float(m))
            _draw(
                out,
                "trendlines",
                f"{mt} % moisture: readings and trendlines as read, "
                "runs in their colours, masses at the line ends",
                plot.plot_trendlines,
                trendlines,
                m,
            )
            _draw(
                out,
                "trendlines",
                f"{mt} % moisture: baseline-corrected readings and lines",
                plot.plot_trendlines,
                trendlines,
                m,
                corrected=True,
            )
        _draw(
            out,
            "baselines",
            "Initial-state (mass 0) lines per moisture and run, with the reference",
            plot.plot_initial_states,
            trendlines,
        )
        tab = _rpm_at(trendlines, table4_pressure)
        if tab is not None:
            _draw(
                out,
                "table4",
                f"rpm against moisture content at {fmt(table4_pressure)} kPa",
                plot.plot_rpm_vs_moisture,
                tab,
            )
    if calibration is not None:
        out.extend(_calibration_figures(calibration))
    return _run_jobs(out, as_png=as_png)


def _calibration_figures(cal) -> list:
    out: list = []
    from . import plot_calibration as pc

    if "period" in cal:
        _draw(
            out,
            "mappings",
            "Drive period against pressure point, with the fitted mappings",
            pc.plot_period,
            cal,
        )
    if "ced" in cal:
        _draw(
            out,
            "mappings",
            "CED against moisture content, with the fitted mappings",
            pc.plot_ced,
            cal,
        )
    if "experiment_rpm" in cal:
        for m in cal["moisture"].values:
            _draw(
                out,
                "model-vs-experiment",
                f"{fmt(float(m))} % moisture: model and experiment rpm against added mass",
                pc.plot_model_vs_experiment,
                cal,
                m,
            )
    return out


def render(stages, *, table4_pressure: float = TABLE4_PRESSURE, **kw) -> str:
    """Draw the figures and build the page for a :class:`sandcal.io.report.Stages`.

    This is what ``sandcal report`` calls; keyword arguments go to :func:`build_report`.
    """
    figures = make_figures(
        stages.experiments,
        stages.trendlines,
        stages.calibration,
        table4_pressure=table4_pressure,
    )
    return build_report(
        stages.experiments,
        stages.trendlines,
        stages.calibration,
        figures=figures,
        inputs=stages.sha256,
        table4_pressure=table4_pressure,
        published_table4=getattr(stages, "published_table4", None),
        **kw,
    )
