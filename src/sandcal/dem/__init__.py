"""Coupled DEM + rigid-body impeller model of the stirring rig, in LAMMPS.

:class:`Simulator` is the LAMMPS implementation of the
:class:`sandcal.seam.Simulate` seam; see ``docs/model.md`` for the model,
its parameters and the mapping of the study's LIGGGHTS contact model.
"""

from .config import PRESETS, resolve
from .simulator import Simulator
from .steady import SteadyRule, steady_state

__all__ = ["PRESETS", "Simulator", "SteadyRule", "resolve", "steady_state"]
