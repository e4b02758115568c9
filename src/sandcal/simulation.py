"""TEMPORARY: the seam moved to :mod:`sandcal.seam`.

This module only re-exports it for the code that others are changing right now
(``sandcal/dem/``, ``sandcal/calibrate.py``, ``sandcal/runcache.py``); the lead
removes it after merging. New code imports :mod:`sandcal.seam`.
"""

from .seam import SimParams, SimResult, Simulate

__all__ = ["SimParams", "SimResult", "Simulate"]
