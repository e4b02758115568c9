"""The section that shows the model: per moisture content, at the middle pressure
point, a snapshot of the bed and the paddle at the end of a calibrated run and
that run's rpm against time with its steady window marked.

The runs come from :func:`sandcal.io.model_runs.find_model_runs` (the run folders
that the calibration's ``model_sim_key`` names); the snapshot is the
``snapshot.jpg`` that every calibration run draws at its end (LAMMPS
``dump image``), the rpm figure is drawn from its ``series.nc`` under the figure
key :func:`figure_key`.
"""

from __future__ import annotations

import base64

from ..kit import Section, esc, figures_for, fmt, missing

SECTION_ID = "model"


def figure_key(moisture: float) -> str:
    """The figures key of the rpm-vs-time figure of *moisture*."""
    return f"model-{float(moisture):g}"


def _snapshot_html(jpeg: bytes, caption: str) -> str:
    data = base64.b64encode(jpeg).decode("ascii")
    return (
        f'<figure><img src="data:image/jpeg;base64,{data}" alt="{esc(caption)}">'
        f"<figcaption>{esc(caption)}</figcaption></figure>"
    )


def snapshot_caption(run) -> str:
    return (
        f"{fmt(run.moisture)} % moisture, {fmt(run.mass)} kg at {fmt(run.point)} kPa: "
        "the bed and the paddle at the end of the calibrated run (sand in front of "
        "the paddle's plane not drawn)"
    )


def rpm_caption(run) -> str:
    return (
        f"{fmt(run.moisture)} % moisture, {fmt(run.mass)} kg at {fmt(run.point)} kPa: "
        "shaft speed against time, the discarded start-up in grey, the steady "
        "window (the last 2W batches) in green with its mean ± standard error"
    )


def model_section(cal, model_runs, figures) -> Section:
    """The model section; *model_runs* as from ``find_model_runs``."""
    sec = Section(SECTION_ID, "The model at a calibrated run")
    if cal is None:
        return sec.add(
            missing("Calibration has not been run yet.", "sandcal calibrate --points 300,400,500")
        )
    if not model_runs:
        return sec.add(missing("The calibration names no calibrated runs to show."))
    sec.add(
        '<p class="note">For each moisture content, the run behind the model rpm at the '
        "middle pressure point (the middle added mass): the picture is LAMMPS "
        "<code>dump image</code> at the end of the run, seen across the paddle; sand "
        "is tan, the impeller red. <code>sandcal simulate</code> makes such a run by "
        "hand, with particle dumps for OVITO or ParaView.</p>"
    )
    for run in model_runs:
        head = f"{fmt(run.moisture)} % moisture"
        if run.mass == run.mass:  # not NaN
            head += f", {fmt(run.mass)} kg at {fmt(run.point)} kPa"
        sec.add(f"<h3>{esc(head)}</h3>")
        if run.folder is not None:
            sec.add(f'<p class="note">Run folder: <code>{esc(run.folder)}</code></p>')
        if run.snapshot is not None:
            sec.add(_snapshot_html(run.snapshot, snapshot_caption(run)))
        figs = figures_for(figures, figure_key(run.moisture))
        sec.add(*figs)
        if run.note:
            sec.add(missing(run.note))
        elif run.series is None:
            sec.add(missing("no time series of this run"))
    return sec
