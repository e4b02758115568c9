"""Figures of the calibration. Each function takes the calibration Dataset and
an optional ``ax`` and returns the Axes; labels come from the ``units`` and
``long_name`` attributes. Plots consume, never compute (the fitted mappings are
evaluated from the coefficients stored in the Dataset)."""

from __future__ import annotations

import numpy as np

from ..calibrate import MAPPINGS


def _ax(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(5.5, 4))
    return ax


def _label(da):
    return f"{da.attrs.get('long_name', da.name)} [{da.attrs.get('units', '')}]"


def _curves(ds, name, x, ax):
    dim = f"{name}_model"
    if f"{name}_fit_coef" not in ds:
        return
    for mname in ds[dim].values:
        coef = ds[f"{name}_fit_coef"].sel({dim: mname}).values
        if not np.any(np.isfinite(coef)):
            continue
        _, f, k = MAPPINGS[str(mname)]
        c = coef[1:2] if str(mname) == "proportional" else coef[:k]
        aic = float(ds[f"{name}_fit_aic"].sel({dim: mname}))
        ax.plot(x, f(x, *c), lw=1, label=f"{mname} (AIC {aic:.1f})")


def plot_period(ds, ax=None):
    """Drive period vs pressure point: pooled with error bars, per run, the
    report's values and the fitted mappings."""
    ax = _ax(ax)
    p = ds["point"].values
    ax.errorbar(
        p,
        ds["period"],
        yerr=ds["period_se"],
        fmt="o",
        color="k",
        capsize=3,
        label="sandcal (pooled baseline)",
    )
    if "period_run" in ds:
        for r in ds["run"].values:
            ax.plot(p, ds["period_run"].sel(run=r), "x", label=f"run {int(r)} baseline")
    if "study_period" in ds and np.any(np.isfinite(ds["study_period"])):
        ax.plot(p, ds["study_period"], "s", mfc="none", color="tab:red", label="report (fix move)")
    x = np.linspace(p.min(), p.max(), 100)
    _curves(ds, "period", x, ax)
    ax.set_xlabel(_label(ds["point"]))
    ax.set_ylabel(_label(ds["period"]))
    ax.legend(fontsize=7)
    return ax


def plot_ced(ds, ax=None):
    """CED vs moisture content with error bars, the report's values and the mappings."""
    ax = _ax(ax)
    m = ds["moisture"].values
    ax.errorbar(m, ds["ced"], yerr=ds["ced_se"], fmt="o", color="k", capsize=3, label="sandcal")
    if "study_ced" in ds:
        ax.plot(m, ds["study_ced"], "s", mfc="none", color="tab:red", label="report")
    x = np.linspace(0, m.max(), 100)
    _curves(ds, "ced", x, ax)
    ax.set_xlabel(_label(ds["moisture"]))
    ax.set_ylabel(_label(ds["ced"]))
    ax.legend(fontsize=7)
    return ax


def plot_model_vs_experiment(ds, moisture, ax=None):
    """Model and experiment rpm vs mass at each pressure point, for one moisture."""
    ax = _ax(ax)
    sel = ds.sel(moisture=moisture)
    for i, p in enumerate(ds["point"].values):
        s = sel.sel(point=p)
        ok = np.isfinite(s["experiment_rpm"].values)
        mass = ds["mass"].values[ok]
        color = f"C{i}"
        ax.errorbar(
            mass,
            s["experiment_rpm"].values[ok],
            yerr=s["experiment_rpm_se"].values[ok],
            fmt="o",
            color=color,
            capsize=3,
            label=f"experiment {p:g} kPa",
        )
        ax.plot(
            mass,
            s["model_rpm"].values[ok],
            "--s",
            color=color,
            mfc="none",
            label=f"model {p:g} kPa",
        )
    ax.set_title(f"{float(moisture):g} % moisture")
    ax.set_xlabel(_label(ds["mass"]))
    ax.set_ylabel(f"steady shaft speed [{ds['model_rpm'].attrs.get('units', '')}]")
    ax.legend(fontsize=7)
    return ax
