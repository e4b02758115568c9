"""Figures of the fit stage. Each function takes a Dataset and an optional
``ax`` and returns the Axes; they draw what the Dataset holds and compute
nothing (the lines are evaluated by :mod:`sandcal.fit`)."""

from __future__ import annotations

import numpy as np

from .. import schema

#: Colours of the runs, as in the study (run 1 blue, run 2 red).
RUN_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")
# regime code -> (marker, filled, label)
_MARKERS = {
    0: ("x", True, "stalled"),
    1: ("o", False, "free rotation"),
    2: ("o", True, "contact"),
    3: ("s", True, "initial state"),
}


def _ax(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(8, 5.5))
    return ax


def _label(da, fallback):
    name = da.attrs.get("long_name", fallback)
    units = da.attrs.get("units", "")
    return f"{name} [{units}]" if units else name


def _fmt(v):
    return f"{float(v):g}"


def plot_trendlines(trend, moisture, ax=None, *, corrected=False):
    """Readings and trendlines of one moisture content, runs in their colours.

    Parameters
    ----------
    trend : xarray.Dataset
        ``trendlines.nc``.
    moisture : float
        Moisture content [percent].
    corrected : bool
        Draw the baseline-corrected readings and lines instead.
    """
    ax = _ax(ax)
    t = trend.sel({schema.MOISTURE: moisture})
    yname = "rpm_corrected" if corrected else "rpm"
    lname = "fitted_rpm_corrected" if corrected else "fitted_rpm"
    x = t[schema.PRESSURE].values
    pmax = float(x.max())
    ends = []
    seen_regimes = set()
    for k, run in enumerate(t[schema.RUN].values):
        colour = RUN_COLOURS[k % len(RUN_COLOURS)]
        tr = t.sel({schema.RUN: run})
        for code, (marker, filled, _) in _MARKERS.items():
            sel = tr[yname].where(tr["regime"] == code)
            xs = np.broadcast_to(
                x[None, :, None], sel.transpose(schema.MASS, schema.PRESSURE, schema.REPEAT).shape
            )
            ys = sel.transpose(schema.MASS, schema.PRESSURE, schema.REPEAT).values
            ok = np.isfinite(ys)
            if not ok.any():
                continue
            seen_regimes.add(code)
            style = (
                {"c": colour}
                if marker == "x"
                else {"facecolors": colour if filled else "none", "edgecolors": colour}
            )
            ax.scatter(xs[ok], ys[ok], s=10, marker=marker, linewidths=0.8, alpha=0.6, **style)
        for mass in tr[schema.MASS].values:
            line = tr[lname].sel({schema.MASS: mass}).values
            shown = np.where(line >= 0, line, np.nan)
            if np.isfinite(shown).any():
                ax.plot(x, shown, color=colour, lw=1.2)
                ends.append((float(shown[np.isfinite(shown)][-1]), float(mass), colour))
    free = [
        float(m)
        for m in t[schema.MASS].values
        if bool((t["line_status"].sel({schema.MASS: m}) == 2).any())
    ]
    # each run's line labelled with its mass at its end, in the run's colour; the
    # initial state carries the free-rotation masses that turn on it
    for y, m, colour in ends:
        text = f"0–{_fmt(max(free))} kg" if (m == 0 and free) else f"{_fmt(m)} kg"
        ax.annotate(
            text,
            (pmax, y),
            xytext=(4, 0),
            textcoords="offset points",
            va="center",
            fontsize=7,
            color=colour,
        )
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color=RUN_COLOURS[k % len(RUN_COLOURS)], label=f"run {r}")
        for k, r in enumerate(t[schema.RUN].values)
    ]
    handles += [
        Line2D(
            [],
            [],
            ls="",
            marker=_MARKERS[c][0],
            color="grey",
            markerfacecolor="grey" if _MARKERS[c][1] else "none",
            label=_MARKERS[c][2],
        )
        for c in sorted(seen_regimes)
    ]
    ax.legend(handles=handles, loc="upper left", fontsize=8)
    ax.set_xlim(float(x.min()), pmax * 1.12)
    ax.set_ylim(bottom=0)
    ax.set_xlabel(_label(trend[schema.PRESSURE], "pressure"))
    ax.set_ylabel(_label(trend[yname], "rpm").replace("[1/min]", "[rpm]"))
    what = "corrected to the reference initial state" if corrected else "as read"
    ax.set_title(f"{_fmt(moisture)} % moisture: readings and trendlines ({what})")
    return ax


def plot_initial_states(trend, ax=None):
    """Each run's initial-state (mass 0) line and the pooled reference."""
    ax = _ax(ax)
    x = trend[schema.PRESSURE].values
    import matplotlib as mpl

    cmap = mpl.colormaps["viridis"]
    moist = trend[schema.MOISTURE].values
    styles = ("-", "--", ":", "-.")
    for i, m in enumerate(moist):
        colour = cmap(i / max(len(moist) - 1, 1))
        for k, run in enumerate(trend[schema.RUN].values):
            b = trend["baseline_rpm"].sel({schema.MOISTURE: m, schema.RUN: run}).values
            if not bool(trend["baseline_valid"].sel({schema.MOISTURE: m, schema.RUN: run})):
                continue
            ax.plot(
                x,
                np.where(b >= 0, b, np.nan),
                color=colour,
                ls=styles[k % len(styles)],
                label=f"{_fmt(m)} %, run {run}",
            )
    ref = trend["baseline_ref_rpm"].values
    ax.plot(x, np.where(ref >= 0, ref, np.nan), color="black", lw=2.5, label="reference (pooled)")
    rng = trend["baseline_range_rpm"]
    if rng.notnull().any():
        ax.text(
            0.98,
            0.02,
            f"spread at {_fmt(x.max())} kPa: {float(rng[-1]):.0f} rpm",
            transform=ax.transAxes,
            ha="right",
            va="bottom",
            fontsize=8,
        )
    ax.set_ylim(bottom=0)
    ax.set_xlabel(_label(trend[schema.PRESSURE], "pressure"))
    ax.set_ylabel("initial-state rpm (mass 0) [rpm]")
    ax.set_title("Initial states per moisture content and run")
    ax.legend(fontsize=7, ncol=2)
    return ax


def plot_rpm_vs_moisture(table, ax=None, masses=None, *, corrected=True):
    """rpm against moisture content at fixed masses, from :func:`sandcal.fit.rpm_at`.

    Parameters
    ----------
    table : xarray.Dataset
        ``rpm_at(trend, pressure)``.
    masses : sequence of float, optional
        Masses to draw [kg]; default the initial state (0 kg) and every mass in
        contact with the sand at two or more moisture contents.
    corrected : bool
        Draw the baseline-corrected values (default) or the values as read.
    """
    ax = _ax(ax)
    name = "pooled_rpm_corrected" if corrected else "pooled_rpm"
    pooled = table[name]
    sd = table[name + "_sd"]
    if masses is None:
        contact = (table["regime"] == 2).any(schema.RUN)
        masses = [
            float(m)
            for m in pooled[schema.MASS].values
            if float(m) == 0 or int(contact.sel({schema.MASS: m}).sum()) >= 2
        ]
    x = pooled[schema.MOISTURE].values
    for m in masses:
        y = pooled.sel({schema.MASS: m}).values
        e = sd.sel({schema.MASS: m}).values
        ax.errorbar(x, y, yerr=np.nan_to_num(e), marker="o", capsize=3, label=f"{_fmt(m)} kg")
    p = _fmt(table.attrs.get("pressure", np.nan))
    what = "corrected to the reference initial state" if corrected else "as read"
    ax.set_xlabel(_label(table[schema.MOISTURE], "moisture"))
    ax.set_ylabel(f"rpm at {p} kPa [rpm]")
    ax.set_title(
        f"rpm against moisture content at {p} kPa, {what}\n(mean of runs; bars: between-run sd)"
    )
    ax.set_ylim(bottom=0)
    ax.legend(title="added mass", fontsize=8)
    return ax
