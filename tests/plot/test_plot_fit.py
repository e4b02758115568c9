"""The fit figures draw what the trendlines hold (they compute nothing)."""

from __future__ import annotations

import matplotlib.pyplot as plt  # the Agg backend is set in conftest.py
import numpy as np
import pytest

from _fit_data import make_experiments
from sandcal.fit import fit_trendlines, rpm_at
from sandcal.plot import fit as plot


@pytest.fixture(scope="module")
def trend():
    return fit_trendlines(make_experiments(seed=2)[0])


def test_trendlines_figure_lines_colours_and_labels(trend):
    fig, ax = plt.subplots()
    out = plot.plot_trendlines(trend, 2.0, ax=ax)
    assert out is ax
    t = trend.sel(moisture=2.0)
    n_lines = int(t["fitted_rpm"].notnull().any("pressure").sum())
    assert len(ax.lines) == n_lines
    # drawn lines are the stored fitted values (>= 0 part), runs in two colours
    colours = {ln.get_color() for ln in ax.lines}
    assert colours == {"tab:blue", "tab:red"}
    line = ax.lines[0]
    x, y = line.get_data()
    np.testing.assert_allclose(x, t["pressure"].values)
    labels = [a.get_text() for a in ax.texts]
    assert "10 kg" in labels and "12.5 kg" in labels
    assert "0–2.5 kg" in labels  # the free-rotation masses sit on the initial state
    assert "[kPa]" in ax.get_xlabel()
    plt.close(fig)


def test_corrected_trendlines_figure(trend):
    ax = plot.plot_trendlines(trend, 0.0, corrected=True)
    ys = np.concatenate([ln.get_ydata() for ln in ax.lines])
    want = trend["fitted_rpm_corrected"].sel(moisture=0.0).values
    want = want[np.isfinite(want) & (want >= 0)]
    np.testing.assert_allclose(np.sort(ys[np.isfinite(ys)]), np.sort(want))
    plt.close(ax.figure)


def test_initial_states_figure(trend):
    ax = plot.plot_initial_states(trend)
    # one line per valid baseline plus the reference
    assert len(ax.lines) == int(trend["baseline_valid"].sum()) + 1
    ref = ax.lines[-1].get_ydata()
    np.testing.assert_allclose(
        ref[np.isfinite(ref)], trend["baseline_ref_rpm"].values[np.isfinite(ref)]
    )
    plt.close(ax.figure)


def test_rpm_vs_moisture_figure(trend):
    tab = rpm_at(trend, 600)
    ax = plot.plot_rpm_vs_moisture(tab, masses=[7.5, 10.0])
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["7.5 kg", "10 kg"]
    ax2 = plot.plot_rpm_vs_moisture(tab, corrected=False, masses=[10.0])
    assert "as read" in ax2.get_title()
    plt.close("all")


@pytest.mark.slow
def test_fit_command_draws_the_figures(tmp_path):
    from sandcal import cli
    from sandcal.io.experiments import write_experiments

    ds, _ = make_experiments(seed=3)
    write_experiments(ds, tmp_path / "experiments.nc")
    assert cli.main(["fit", "--processed", str(tmp_path), "--at", "650"]) == 0
    names = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert names == [
        "initial_states.png",
        "rpm_vs_moisture_650kPa.png",
        "trendlines_0pct.png",
        "trendlines_0pct_corrected.png",
        "trendlines_2pct.png",
        "trendlines_2pct_corrected.png",
    ]
    assert all((tmp_path / "figures" / n).stat().st_size > 10_000 for n in names)
