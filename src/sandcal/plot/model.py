"""Figures of one DEM run: its rpm against time with the steady-state rule's
windows marked, and its snapshot picture.

The steady speed of a run is the mean of the last ``2W`` batch means after the
start-up transient (:mod:`sandcal.dem.steady`); :func:`steady_window` gives
that span from the run's ``series.nc`` (its attribute ``steady_rule``).
"""

from __future__ import annotations

import json

import numpy as np


def steady_window(series) -> tuple[float, float, float] | None:
    """``(t_discard, start, end)`` [s] of the window that gives the steady rpm of
    *series* (a run's ``series.nc``), or None when its rule is not recorded or
    no batch is complete."""
    from ..dem.steady import SteadyRule, batch_means

    text = series.attrs.get("steady_rule")
    if not text:
        return None
    rule = SteadyRule(**json.loads(text))
    t = np.asarray(series["time"].values, float)
    b = batch_means(t, np.asarray(series["rpm"].values, float), rule.t_start, rule.batch)
    if b.size == 0:
        return None
    end = rule.t_start + b.size * rule.batch
    start = rule.t_start + max(0, b.size - 2 * rule.window) * rule.batch
    return rule.t_discard, float(start), float(end)


def plot_run_rpm(series, ax=None, title: str | None = None):
    """Shaft speed of one run against simulated time, the discarded start-up
    shaded grey, the steady window shaded and its mean ± standard error drawn.

    Parameters
    ----------
    series : xarray.Dataset
        A run's ``series.nc`` (``time`` [s], ``rpm`` [1/min]; attrs
        ``steady_rule``, ``steady_rpm``, ``steady_rpm_se``, ``steady``).
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 3.4))
    t = np.asarray(series["time"].values, float)
    rpm = np.asarray(series["rpm"].values, float)
    ax.plot(t, rpm, lw=0.8, color="C0", label="shaft speed")
    win = steady_window(series)
    if win is not None:
        t_discard, a, b = win
        ax.axvspan(0.0, t_discard, color="0.85", lw=0, label="start-up (discarded)")
        ax.axvspan(a, b, color="C2", alpha=0.18, lw=0, label="steady window")
    mean = series.attrs.get("steady_rpm")
    se = series.attrs.get("steady_rpm_se")
    if mean is not None and np.isfinite(mean):
        x0, x1 = (win[1], win[2]) if win is not None else (t[0], t[-1])
        se = float(se) if se is not None and np.isfinite(se) else 0.0
        ax.plot([x0, x1], [mean, mean], color="C3", lw=1.5, label=f"{mean:.1f} ± {se:.1f} rpm")
        ax.fill_between([x0, x1], mean - se, mean + se, color="C3", alpha=0.25, lw=0)
    steady = series.attrs.get("steady")
    if title is None:
        title = "rpm of the run"
    if steady is not None and not int(steady):
        title += " (not steady by the end)"
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("shaft speed [1/min]")
    ax.set_xlim(0.0, float(t[-1]) if t.size else 1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return ax
