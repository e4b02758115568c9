"""Trendlines of rpm against pressure: regimes, OLS and errors-in-variables fits,
pooled lines, the initial-state baseline correction and calibration targets.

The public API:

* :func:`fit_trendlines` ``(experiments) -> trendlines``
* :func:`calibration_targets` ``(trendlines, points) -> targets``
* :func:`rpm_at` ``(trendlines, pressure) -> table`` (the study's Table 4)
* :func:`line_summary` ``(trendlines, moisture, mass, run)``: statsmodels summary
* :func:`summary` ``(trendlines) -> str``
"""

from .core import CONFIDENCE, FREE_K, MIN_POINTS, R2_MIN, fit_trendlines
from .spec import REGIME_MEANINGS, STATUS_MEANINGS, TARGETS, TRENDLINES_ALL
from .summary import LineSummary, line_summary, summary
from .targets import calibration_targets, rpm_at

__all__ = [
    "CONFIDENCE",
    "FREE_K",
    "MIN_POINTS",
    "R2_MIN",
    "REGIME_MEANINGS",
    "STATUS_MEANINGS",
    "TARGETS",
    "TRENDLINES_ALL",
    "LineSummary",
    "calibration_targets",
    "fit_trendlines",
    "line_summary",
    "rpm_at",
    "summary",
]
