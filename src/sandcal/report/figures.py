"""The report's figures: planned per section, drawn with the stages' plot
functions (:mod:`sandcal.plot.fit`, :mod:`sandcal.plot.calibration`)."""

from __future__ import annotations

import contextlib
import io
import logging

from .kit import fmt
from .sections.fit import TABLE4_PRESSURE, rpm_at_or_none

log = logging.getLogger(__name__)


def _draw(jobs, key, caption, fn, *args, **kw):
    """Plan one figure: ``fn(*args, **kw)`` drawn later by :func:`_run_jobs`."""
    jobs.append((key, caption, fn, args, kw))


def _run_jobs(jobs, *, as_png: bool, dpi: int = 96) -> dict[str, list]:
    """Draw the planned figures (with a progress bar); a figure that fails is
    logged and left out, so one broken figure cannot sink the page."""
    import matplotlib.pyplot as plt

    from ..progress import progress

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
    model_runs=None,
) -> dict[str, list]:
    """Draw the report's figures with the stages' plot functions.

    Parameters
    ----------
    experiments, trendlines, calibration : xarray.Dataset or None
        The stage outputs; a stage that is ``None`` contributes nothing.
    table4_pressure : float
        Pressure of the rpm-vs-moisture figure [kPa].
    model_runs : list, optional
        The calibrated runs of the model section
        (:func:`sandcal.io.model_runs.find_model_runs`): their rpm against time.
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
        from ..plot import fit as plot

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
        tab = rpm_at_or_none(trendlines, table4_pressure)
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
    out.extend(_model_figures(model_runs or []))
    return _run_jobs(out, as_png=as_png)


def _model_figures(model_runs) -> list:
    """Plan the rpm-vs-time figure of each calibrated run that has a time series."""
    from ..plot.model import plot_run_rpm
    from .sections.model import figure_key, rpm_caption

    out: list = []
    for run in model_runs:
        if run.series is not None:
            title = f"{fmt(run.moisture)} %, {fmt(run.mass)} kg, {fmt(run.point)} kPa"
            _draw(
                out,
                figure_key(run.moisture),
                rpm_caption(run),
                plot_run_rpm,
                run.series,
                title=title,
            )
    return out


def _calibration_figures(cal) -> list:
    """Plan the figures of the calibration sections."""
    out: list = []
    from ..plot import calibration as pc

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
