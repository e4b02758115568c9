"""The pressure reading error of the regulator gauge: the one model of it.

The operator reads the gauge to its nearest readable mark, so the true
pressure lies anywhere within half a mark spacing of the reading, uniformly.
``pressure_error`` (the half-width, [kPa]) is what ``experiments.nc`` stores
per session; its standard deviation ``pressure_error / sqrt(3)`` is what the
errors-in-variables (York) fit uses.
"""

from __future__ import annotations

import numpy as np

#: Standard deviation of a uniform error per unit of its half-width.
UNIFORM_SD = 1.0 / np.sqrt(3.0)


def pressure_error(resolution):
    """Half-width of the pressure reading error [kPa].

    Parameters
    ----------
    resolution : float or ndarray
        Spacing of the gauge's readable marks [kPa] (``pressure_resolution``
        of a session).
    """
    return resolution / 2.0


def pressure_sd(pressure_error):
    """Standard deviation [kPa] of a uniform reading error of half-width
    *pressure_error* [kPa]: ``pressure_error / sqrt(3)``."""
    return pressure_error * UNIFORM_SD
