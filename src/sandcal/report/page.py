"""The page: :func:`build_report` puts the sections together (pure: Datasets and
figures in, HTML out); :func:`render` draws the figures first."""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping, Sequence

from .figures import make_figures
from .kit import CSP, CSS, Figures, esc
from .sections.calibration import calibration_sections
from .sections.experiments import campaign_section
from .sections.fit import (
    TABLE4_PRESSURE,
    baseline_section,
    r2_section,
    rpm_at_or_none,
    table4_section,
    targets_or_none,
    trendline_section,
)
from .sections.model import model_section
from .sections.provenance import environment_versions, provenance_section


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
    model_runs=None,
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
    model_runs : list, optional
        Per moisture, the calibrated run shown in the model section
        (:func:`sandcal.io.model_runs.find_model_runs`); its rpm figure comes in
        *figures*.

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
    targets = targets_or_none(trendlines, points)

    sections = [
        campaign_section(experiments),
        trendline_section(trendlines, figures),
        r2_section(trendlines),
        baseline_section(trendlines, targets, figures),
        table4_section(
            rpm_at_or_none(trendlines, float(table4_pressure)),
            targets,
            float(table4_pressure),
            figures,
            trendlines is not None,
            published_table4 if float(table4_pressure) == TABLE4_PRESSURE else None,
        ),
    ]
    sections.extend(calibration_sections(calibration, figures))
    sections.append(model_section(calibration, model_runs, figures))
    sections.append(
        provenance_section(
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
    nav = "".join(f'<a href="#{s.id}">{esc(s.title)}</a>' for s in sections)
    body = "\n".join(s.render() for s in sections)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{CSP}">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>sandcal report</title>
<style>{CSS}</style>
</head>
<body>
<header><h1>sandcal report</h1>
<p>Stages present: {esc(", ".join(stages) or "none")} · built {esc(created)} ·
sandcal {esc(versions.get("sandcal", "?"))}</p></header>
<nav>{nav}</nav>
<main>
{body}
</main>
</body>
</html>
"""


def render(stages, *, table4_pressure: float = TABLE4_PRESSURE, **kw) -> str:
    """Draw the figures and build the page for a :class:`sandcal.io.report.Stages`.

    This is what ``sandcal report`` calls; keyword arguments go to :func:`build_report`.
    """
    figures = make_figures(
        stages.experiments,
        stages.trendlines,
        stages.calibration,
        table4_pressure=table4_pressure,
        model_runs=getattr(stages, "model_runs", None),
    )
    return build_report(
        stages.experiments,
        stages.trendlines,
        stages.calibration,
        figures=figures,
        inputs=stages.sha256,
        table4_pressure=table4_pressure,
        published_table4=getattr(stages, "published_table4", None),
        model_runs=getattr(stages, "model_runs", None),
        **kw,
    )
