"""Figures of the stages, one module per stage: :mod:`~sandcal.plot.fit` (the
trendlines, the initial states, rpm against moisture) and
:mod:`~sandcal.plot.calibration` (the mappings, model against experiment).

Each function takes a Dataset and an optional ``ax`` and returns the Axes; plots
consume, never compute.
"""

from .calibration import plot_ced, plot_model_vs_experiment, plot_period
from .fit import plot_initial_states, plot_rpm_vs_moisture, plot_trendlines

__all__ = [
    "plot_ced",
    "plot_initial_states",
    "plot_model_vs_experiment",
    "plot_period",
    "plot_rpm_vs_moisture",
    "plot_trendlines",
]
