"""The sections of the fit stage over ``trendlines.nc``: the trendlines, their R²,
the initial-state baselines and the Table 4-style rpm at one pressure."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

from ..kit import Cell, Section, coord_text, esc, figures_for, fmt, isodate, missing, pm, table

log = logging.getLogger(__name__)

#: The pressure of the study's Table 4 [kPa].
TABLE4_PRESSURE = 700.0
#: The study's lowest accepted R² (used when the trendlines do not say).
DEFAULT_R2_MIN = 0.915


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


def r2_section(tr) -> Section:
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
            rows.append([coord_text(mass), *cells])
        if rows:
            tables.append(
                table(
                    ["mass [kg]", *[f"run {r}" for r in runs]],
                    rows,
                    caption=f"{coord_text(m)} % moisture",
                )
            )
    sec.add('<div class="row">' + "\n".join(tables) + "</div>")
    head = f"<p><b>{n_bad}</b> line(s) below R² = {fmt(r2_min)}"
    head += (": " + "; ".join(esc(x) for x in low) + ".</p>") if low else ".</p>"
    sec.parts.insert(1, head)
    return sec


def trendline_section(tr, figures) -> Section:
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
    figs = figures_for(figures, "trendlines")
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
                        coord_text(m),
                        coord_text(mass),
                        coord_text(r),
                        pm(sl, g["slope_se"]),
                        pm(float(tr["intercept"].sel(key)), g["intercept_se"]),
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


def baseline_section(tr, targets, figures) -> Section:
    sec = Section("baselines", "Initial-state baselines")
    if tr is None:
        return sec.add(missing("No trendlines yet.", "sandcal fit"))
    sec.add(
        '<p class="note">The mass-0 line of each run is that day\'s initial state: the motor '
        "turning the paddle with no sand. It differs from day to day, so every run's rpm is "
        "corrected to the reference initial state (the mean of the valid mass-0 lines): "
        "rpm − baseline<sub>run</sub>(p) + baseline<sub>ref</sub>(p).</p>"
    )
    sec.add(*figures_for(figures, "baselines"))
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
            row = [coord_text(m), coord_text(r)]
            row.append(isodate(tr["session_date"].sel(key).values) if "session_date" in tr else "–")
            row.append(pm(a, float(tr["baseline_intercept_se"].sel(key))))
            row.append(
                pm(float(tr["baseline_slope"].sel(key)), float(tr["baseline_slope_se"].sel(key)))
            )
            if targets is not None:
                row += [float(targets["baseline_rpm"].sel(moisture=m, run=r, point=p)) for p in pts]
            row.append(bool(tr["baseline_valid"].sel(key)) if "baseline_valid" in tr else "–")
            rows.append(row)
    if "baseline_ref_intercept" in tr:
        ref = ["reference", "pooled", "–"]
        ref.append(pm(float(tr["baseline_ref_intercept"]), float(tr["baseline_ref_intercept_se"])))
        ref.append(pm(float(tr["baseline_ref_slope"]), float(tr["baseline_ref_slope_se"])))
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
        sec.add(f"<p>Spread of the initial states over runs and moistures: {esc(spread)}.</p>")
    return sec


def rpm_at_or_none(trendlines, pressure):
    if trendlines is None:
        return None
    from ...fit import rpm_at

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
        rows.append([coord_text(mass), *[v if math.isnan(v) else round(v, digits) for v in vals]])
    return rows


def _published_table4(df) -> str:
    """The study's own Table 4 (``labdata/table4_rpm_700kPa.csv``) for comparison."""
    moist = sorted({float(m) for m in df["moisture_percent"]})
    rows = {}
    for rec in df.itertuples(index=False):
        lo, hi = float(rec.mass_from_kg), float(rec.mass_to_kg)
        key = (lo, hi)
        label = coord_text(lo) if lo == hi else f"{coord_text(lo)}–{coord_text(hi)}"
        rows.setdefault(key, [label, *[math.nan] * len(moist)])
        rows[key][1 + moist.index(float(rec.moisture_percent))] = float(rec.rpm)
    return table(
        ["mass [kg]", *[f"{fmt(m)} % moisture" for m in moist]],
        [rows[k] for k in sorted(rows)],
        caption="The study's published Table 4 (labdata/), for comparison",
    )


def table4_section(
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
    sec.add(*figures_for(figures, "table4"))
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


def targets_or_none(trendlines, points: Sequence[float]):
    """``sandcal.fit.calibration_targets`` at *points*, or ``None`` where unavailable."""
    if trendlines is None:
        return None
    from ...fit import calibration_targets

    try:
        return calibration_targets(trendlines, list(points))
    except Exception as exc:  # noqa: BLE001 - the page still shows what it can
        log.warning("could not evaluate the trendlines at %s kPa: %s", points, exc)
        return None
