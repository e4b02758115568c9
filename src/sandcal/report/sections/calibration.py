"""The sections of the calibrate stage over ``calibration.nc``: the calibration
mappings, model against experiment, and every simulation run."""

from __future__ import annotations

import math

import numpy as np

from ..kit import (
    Cell,
    Section,
    coord_text,
    esc,
    figures_for,
    fmt,
    json_attr,
    missing,
    num,
    pm,
    r1,
    table,
)

#: The columns of the simulation table: variable -> header.
_SIM_COLUMNS = [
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


def calibration_sections(cal, figures) -> list[Section]:
    """The three calibration sections: mappings, model vs experiment, simulations."""
    mapping = Section("mappings", "Calibration mappings")
    mve = Section("model-vs-experiment", "Model vs experiment")
    runs = Section("simulations", "Simulation runs")
    if cal is None:
        note = missing(
            "Calibration has not been run yet.", "sandcal calibrate --points 300,400,500"
        )
        return [mapping.add(note), mve.add(note), runs.add(note)]
    ident, sim_name = _simulator(cal)
    if "standin" in str(sim_name):
        warn = (
            '<p class="missing">These numbers come from the analytic stand-in simulator '
            "(<code>sandcal.standin</code>), a demonstration with a known answer, not the "
            "LAMMPS model of the rig. <code>sandcal calibrate --preset fast</code> calibrates "
            "the DEM model.</p>"
        )
        for s in (mapping, mve, runs):
            s.add(warn)
    _add_mappings(mapping, cal, ident, sim_name)
    mapping.add(*figures_for(figures, "mappings"))
    _add_model_vs_experiment(mve, cal)
    mve.add(*figures_for(figures, "model-vs-experiment"))
    if "sim" in cal.dims:
        _add_simulations(runs, cal)
    runs.add(*figures_for(figures, "simulations"))
    return [mapping, mve, runs]


def _simulator(cal) -> tuple:
    """The simulator identity of *cal* and its name."""
    ident = json_attr(cal, "simulator_identity", {})
    sim_name = ident.get("simulator", "?") if isinstance(ident, dict) else str(ident)
    return ident, sim_name


def _add_mappings(mapping: Section, cal, ident, sim_name) -> None:
    """The simulator, the drive and CED tables, and the fitted mappings."""
    best = json_attr(cal, "best_mapping", {}) or {}
    mapping.add(
        f'<p class="note">Simulator: <code>{esc(sim_name)}</code>'
        + (
            f", preset <code>{esc(ident.get('preset'))}</code>"
            if isinstance(ident, dict) and ident.get("preset")
            else ""
        )
        + ". Stage 1 finds the drive period at each pressure point from the no-sand "
        "initial state; stage 2 the motor stall torque from dry sand; stage 3 the cohesion "
        "energy density (CED) per moisture content, with the bulk density of the moist bed "
        "where it is calibrated. " + esc(cal.attrs.get("stage_coupling", "")) + "</p>"
    )
    if "point" in cal.coords:
        mapping.add(_drive_table(cal))
    if "ced" in cal:
        mapping.add(_ced_table(cal))
        from ...calibrate.summary import identification_notes

        for note in identification_notes(cal):
            mapping.add(f'<p class="missing">{esc(note)}</p>')
    from ...calibrate.summary import fidelity_notes

    for note in fidelity_notes(cal):
        mapping.add(f'<p class="note">{esc(note)}</p>')
    bound = json_attr(cal, "at_search_bound", []) or []
    if bound:
        mapping.add(
            '<p class="missing">At the bound of the search, so without a standard error: '
            + esc(", ".join(str(b) for b in bound))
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


def _drive_table(cal) -> str:
    """Stages 1 and 2: period, stall torque and friction per pressure point."""
    runs_ = [v.item() for v in cal["run"].values] if "period_run" in cal else []
    rows = []
    for p in cal["point"].values:
        row = [
            coord_text(p),
            pm(num(cal, "period", point=p), num(cal, "period_se", point=p)),
            num(cal, "study_period", point=p),
            *[
                pm(
                    num(cal, "period_run", point=p, run=r),
                    num(cal, "period_run_se", point=p, run=r),
                )
                for r in runs_
            ],
            pm(num(cal, "t_stall", point=p), num(cal, "t_stall_se", point=p)),
            num(cal, "friction_coefficient", point=p),
            num(cal, "baseline_ref_rpm", point=p),
        ]
        rows.append(row)
    return table(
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


def _bulk_cell(cal, m) -> str:
    """The bulk density at *m*: ``value ± se (prior p)`` if calibrated, else ``value (input)``."""
    if "bulk_density" not in cal:
        return "–"
    b = num(cal, "bulk_density", moisture=m)
    if b <= 0:
        return "simulator default (input)"
    if int(num(cal, "bulk_density_calibrated", moisture=m)):
        prior = fmt(num(cal, "bulk_density_prior", moisture=m))
        return f"{pm(b, num(cal, 'bulk_density_se', moisture=m))} (prior {prior})"
    return f"{fmt(b)} (input)"


def _ced_table(cal) -> str:
    """Stage 3: CED (and the bulk density) per moisture content, beside the study's CED."""
    rows = [
        [
            coord_text(m),
            pm(num(cal, "ced", moisture=m), num(cal, "ced_se", moisture=m)),
            num(cal, "study_ced", moisture=m),
            _bulk_cell(cal, m),
        ]
        for m in cal["moisture"].values
    ]
    return table(
        ["moisture [%]", "CED ± se [J/m³]", "study's CED [J/m³]", "bulk density [kg/m³]"],
        rows,
        caption="Cohesion energy density and bulk density of the bed per moisture content "
        "(stage 3; a calibrated bulk density has a prior centred on labdata/bulk_density.csv)",
    )


def _mapping_table(cal, name: str, best: str | None, x_label: str) -> str:
    """The fitted mappings of *name*, compared by AIC."""
    dim = f"{name}_model"
    if f"{name}_fit_coef" not in cal:
        return ""
    coefs = [str(c) for c in cal["coef"].values] if "coef" in cal.coords else []
    rows = []
    for model in cal[dim].values:
        c = cal[f"{name}_fit_coef"].sel({dim: model}).values
        se = cal[f"{name}_fit_coef_se"].sel({dim: model}).values
        formula = str(cal[f"{name}_fit_formula"].sel({dim: model}).values)
        cells = [pm(float(a), float(b)) for a, b in zip(c, se, strict=True)]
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


def _add_model_vs_experiment(mve: Section, cal) -> None:
    """The RMS difference and one table per moisture in the layout of Tables 5–7."""
    rms, mx = cal.attrs.get("rms_difference"), cal.attrs.get("max_abs_difference")
    if rms is not None:
        mve.add(
            f"<p>Model − experiment over {esc(cal.attrs.get('n_points', '?'))} points: "
            f"RMS <b>{fmt(float(rms))} rpm</b>, max |difference| <b>{fmt(float(mx))} rpm</b> "
            f"(the study: RMS {fmt(float(cal.attrs.get('study_rms_difference', math.nan)))}"
            f" rpm, max {fmt(float(cal.attrs.get('study_max_abs_difference', math.nan)))}"
            " rpm).</p>"
        )
    mve.add(
        '<p class="note">Experiment: baseline-corrected trendline rpm pooled over the runs, '
        "± its standard error; model: simulated steady rpm at the calibrated parameters. "
        "Laid out like the study's Tables 5–7."
        + (
            " A model value marked (s) is the corrected surrogate's, not a run "
            "(a multi-fidelity calibration)."
            if "fidelity" in cal.attrs
            else ""
        )
        + "</p>"
    )
    if "experiment_rpm" not in cal:
        return
    for m in cal["moisture"].values:
        sel = cal.sel(moisture=m)
        masses = [
            k for k in cal["mass"].values if bool(sel["experiment_rpm"].sel(mass=k).notnull().any())
        ]
        if not masses:
            continue
        rows = []
        for p in cal["point"].values:
            s = sel.sel(point=p)
            per = num(cal, "period", point=p)
            head = f"{fmt(float(p))} kPa (period {fmt(per)} s)"
            rows.append([head, "model [rpm]", *[_model_cell(s, k) for k in masses]])
            rows.append(
                [
                    "",
                    "experiment [rpm]",
                    *[
                        pm(num(s, "experiment_rpm", mass=k), num(s, "experiment_rpm_se", mass=k))
                        for k in masses
                    ],
                ]
            )
            rows.append(
                ["", "difference [rpm]", *[r1(num(s, "difference", mass=k)) for k in masses]]
            )
        mve.add(
            table(
                ["point", "", *[f"{coord_text(float(k))} kg" for k in masses]],
                rows,
                caption=f"{fmt(float(m))} % moisture (CED {fmt(num(cal, 'ced', moisture=m))} J/m³)",
            )
        )


def _model_cell(s, k):
    """The model rpm at mass *k*; marked "(s)" where a multi-fidelity
    calibration took it from the corrected surrogate instead of a run."""
    from ...calibrate.spec import SURROGATE_KEY

    v = r1(num(s, "model_rpm", mass=k))
    if "model_sim_key" in s and str(s["model_sim_key"].sel(mass=k).values) == SURROGATE_KEY:
        return Cell(f"{fmt(v)} (s)")
    return v


def _add_simulations(runs: Section, cal) -> None:
    """The table of every simulation used; failed ones highlighted."""
    n = cal.sizes["sim"]
    status = [str(v) for v in cal["sim_status"].values] if "sim_status" in cal else []
    n_failed = sum(s != "ok" for s in status)
    runs.add(
        f"<p>{n} simulations used: {esc(cal.attrs.get('n_simulations_new', '?'))} run by "
        f"this calibration, {esc(cal.attrs.get('n_simulations_cached', '?'))} from the run "
        f"cache; {n_failed} failed. Simulation wall time "
        f"{fmt(float(cal.attrs.get('simulation_wall_s', math.nan)))} s; DEM noise "
        f"{fmt(float(cal.attrs.get('dem_noise_rpm', math.nan)))} rpm (seed replicates), "
        f"solver tolerance {fmt(float(cal.attrs.get('tolerance_rpm', math.nan)))} rpm.</p>"
    )
    cols = [(v, h) for v, h in _SIM_COLUMNS if v in cal]
    rows = []
    for i in range(n):
        row = [i, *(_sim_cell(v, cal[v].values[i]) for v, _ in cols)]
        if "sim_status" in cal and str(cal["sim_status"].values[i]) != "ok":
            row = [Cell(c.text if isinstance(c, Cell) else fmt(c), "bad") for c in row]
        rows.append(row)
    runs.add(
        '<div class="scroll">' + table(["#", *[h for _, h in cols]], rows, digits=4) + "</div>"
    )


def _sim_cell(v: str, x):
    """The table cell of variable *v* of one simulation."""
    if v == "sim_key":
        x = str(x)[:12]
    elif v in ("sim_steady", "sim_cached"):
        x = bool(x)
    elif isinstance(x, np.generic):
        x = x.item()
    if v in ("sim_rpm", "sim_rpm_se") and isinstance(x, float):
        x = r1(x)
    elif v == "sim_mass" and isinstance(x, float):
        x = Cell(coord_text(x))
    elif v == "sim_sand_torque" and isinstance(x, float) and not math.isnan(x):
        x = round(x, 4) + 0.0
    if isinstance(x, str) and v != "sim_key" and not x:
        x = "–"
    return x
