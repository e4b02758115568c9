"""The section of the ingest stage: the campaign summary of ``experiments.nc``."""

from __future__ import annotations

import json
import math

import numpy as np

from ..kit import Section, coord_text, esc, fmt, isodate, missing, table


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


def campaign_section(ex) -> Section:
    """The campaign summary: what the lab logs hold, and one row per session."""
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
        ("moisture contents [%]", ", ".join(coord_text(v) for v in ex["moisture"].values)),
        ("runs", ", ".join(coord_text(v) for v in ex["run"].values)),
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
        '<dl class="kv">'
        + "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in facts)
        + "</dl>"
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
            row = [coord_text(m), coord_text(r)]
            row.append(isodate(sel["session_date"].values) if "session_date" in sel else "–")
            row.append(
                float(sel["ambient_temperature"]) if "ambient_temperature" in sel else math.nan
            )
            row.append(float(sel["pressure_error"]) if "pressure_error" in sel else math.nan)
            row.append(f"{coord_text(float(masses.min()))}–{coord_text(float(masses.max()))}")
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
