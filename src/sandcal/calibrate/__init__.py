"""Three-stage calibration of the impeller model against the trendline targets.

The calibration receives a simulator callable (``sim(SimParams) -> SimResult``
with ``identity()`` and ``estimate_cost()``) and never imports the DEM model.

Stages (see ``docs/calibration.md`` for the full algorithm):

1. **Drive period per pressure** from the no-sand baseline. With the motor
   model ``T_m = T_stall (1 - w/w0)``, ``w0 = 2 pi/period`` and bearing friction
   ``c w``, the no-sand steady speed is ``w_b = w0 / (1 + c w0/T_stall)``, so
   ``period = 2 pi (1/w_b - c/T_stall)``. Stage 1 is solved *jointly* with
   stage 2: the period is eliminated analytically for every trial ``T_stall``.
2. **Stall torque per pressure** from dry sand (CED = 0): weighted least
   squares over the tested masses.
3. **CED per moisture**: weighted least squares over all masses and points.

The search never grids the simulator: a small monotone surrogate of the sand
torque (:mod:`.surrogate`), fitted to the runs made so far, turns the torque
balance into a closed-form rpm prediction for any drive (:mod:`.search`).

One module per concern:

* :mod:`.settings`: the knobs of the search (:class:`Settings`);
* :mod:`.targets`: which points are fitted (:func:`select_targets`);
* :mod:`.runner`: the runs, their execution and the run cache (:class:`RunCache`);
* :mod:`.surrogate`: the sand-torque surrogate;
* :mod:`.search`: solving on the surrogate and the loop of phases;
* :mod:`.uncertainty`: standard errors and the fitted mappings;
* :mod:`.spec` and :mod:`.result`: the variables of ``calibration.nc`` and the Dataset;
* :mod:`.summary`: the text summary; :mod:`.dryrun`: the plan of ``--dry-run``;
* :mod:`.calibration`: :func:`calibrate`, all of it end to end.
"""

from .calibration import calibrate
from .dryrun import plan, plan_table
from .result import assemble
from .runner import CACHE_FORMAT, Record, RunCache, Runner, make_params, run_key
from .search import Theta, period_for, plan_phases, solve
from .settings import RAD_PER_RPM, Settings
from .spec import CALIBRATION
from .summary import summary
from .surrogate import Surrogate
from .targets import STUDY_SELECTION, Problem, Target, contact_masses, select_targets
from .uncertainty import MAPPINGS, fit_mapping

__all__ = [
    "CACHE_FORMAT",
    "CALIBRATION",
    "MAPPINGS",
    "RAD_PER_RPM",
    "STUDY_SELECTION",
    "Problem",
    "Record",
    "RunCache",
    "Runner",
    "Settings",
    "Surrogate",
    "Target",
    "Theta",
    "assemble",
    "calibrate",
    "contact_masses",
    "fit_mapping",
    "make_params",
    "period_for",
    "plan",
    "plan_phases",
    "plan_table",
    "run_key",
    "select_targets",
    "solve",
    "summary",
]
