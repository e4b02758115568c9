"""The HTML report: one self-contained page over whatever stages have run.

:func:`build_report` is pure: it takes the stage Datasets (any of them may be
``None``), figures already drawn, and provenance mappings, and returns the page
as a string. Nothing here reads or writes files; :mod:`sandcal.io.report` does.
:func:`make_figures` draws the figures with the plot functions of the stages
(:mod:`sandcal.plot.fit`, :mod:`sandcal.plot.calibration`).

The page embeds every figure as a base64 PNG ``data:`` URI and carries its own
CSS, so it opens from a USB stick or an e-mail attachment with no network. A
``Content-Security-Policy`` meta tag forbids any external resource, so a page
that renders correctly is self-contained by construction.

Sections, in order: campaign summary, trendlines per moisture, R² table,
initial-state baselines, Table 4-style rpm at a fixed pressure, calibration
mappings, model vs experiment, simulation runs, provenance. A stage that has
not run is named in its section, with the command that makes it.

The package:

* :mod:`~sandcal.report.kit`: CSS, escaping, number formatting, tables, figures;
* :mod:`~sandcal.report.sections`: one module per stage (``experiments``,
  ``fit``, ``calibration``) plus ``provenance``;
* :mod:`~sandcal.report.figures`: which figure goes in which section;
* :mod:`~sandcal.report.page`: the page itself.
"""

from .figures import make_figures
from .kit import Cell, Figures, Section, figure_html, fmt, missing, table
from .page import build_report, render
from .sections.experiments import is_reconstructed
from .sections.fit import DEFAULT_R2_MIN, TABLE4_PRESSURE
from .sections.provenance import environment_versions

__all__ = [
    "DEFAULT_R2_MIN",
    "TABLE4_PRESSURE",
    "Cell",
    "Figures",
    "Section",
    "build_report",
    "environment_versions",
    "figure_html",
    "fmt",
    "is_reconstructed",
    "make_figures",
    "missing",
    "render",
    "table",
]
