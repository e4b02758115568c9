"""A reconstructed lab campaign in the lab-log format, made from the study's
published tables.

The study's raw logs are not public. What the study publishes is a handful of
trendline values: rpm at 300, 400 and 500 kPa for some masses (Tables 5-7,
"Steady state exp."), rpm at 700 kPa per moisture content and mass (Table 4),
the experiment plan (Table 3) and a description of the regimes. This module
builds, from those tables, a *design*: a linear rpm-against-pressure line per
moisture content and mass, pooled over the runs; then a *campaign*: per run a
day-specific initial-state (motor) line, per step a true pressure near the
gauge mark, and per reading tachometer noise. Everything it writes is
reconstructed, not measured.

Model
-----
For moisture content *w*, added mass *m*, run *r* and true pressure *p* [kPa]
the shaft speed [1/min] is, before noise,

* free rotation (the impeller throws the sand aside; ``m`` up to 7.5 kg dry,
  5 kg moist): the run's initial-state line
  ``n = a0(w) + b0(w) p + d_r(w) p`` clipped at 0;
* sand contact (``sheared``): the design line of ``(w, m)`` shifted by the
  same run offset, ``n = a(w, m) + b(w, m) p + d_r(w) p``, 0 (a stall) where it
  falls to 0 or below;
* ``dried`` (6 %): as sheared, but once the line exceeds the session's
  threshold (200-300 rpm) the sand dries and the shaft returns to the
  initial-state line;
* ``stall`` (8 % above the free-rotation mass): 0 at every pressure.

``d_r(w) = s_r D700(w) / (2 * 700)`` with ``s_r = -1, +1`` for two runs, so the
two runs' mass-0 lines differ by ``D700(w)`` at 700 kPa and the mean over runs
is the design line. The study's odd line (0 %, 10 kg, run 2, a different
slope) is an extra split ``+-delta(p)`` between the runs that keeps the mean,
makes run 1 parallel to its own initial-state line and gives the two runs
drops of about 40 and 90 rpm at 300 kPa.

Each step's true pressure is the gauge mark plus a normal error
(``pressure_sd``, cut at half the gauge resolution); rpm follows the true
pressure, the lab sheet records the mark. Readings get normal noise
(``noise_sd``) and are rounded to the tachometer's 0.1 rpm; a few show ``OL``.
"""

from .campaign import (
    BUNDLED_SEED,
    MATERIAL,
    REGENERATE,
    STUDY_SESSIONS,
    Campaign,
    SynthSession,
    campaign,
    readme_text,
    run_lines,
    study_campaign,
    true_rpm,
)
from .design import (
    ASSUMED_BASE_700,
    DRIED,
    DRY_THRESHOLD,
    DRYING_MOISTURES,
    FREE,
    FREE_MASS_DRY,
    FREE_MASS_MOIST,
    NO_GRADIENT_FROM,
    ODD_LINES,
    REGIMES,
    RUN_SPREAD_700,
    SHEARED,
    STALL,
    generic_design,
    study_design,
)

__all__ = [
    "ASSUMED_BASE_700",
    "BUNDLED_SEED",
    "DRIED",
    "DRYING_MOISTURES",
    "DRY_THRESHOLD",
    "FREE",
    "FREE_MASS_DRY",
    "FREE_MASS_MOIST",
    "MATERIAL",
    "NO_GRADIENT_FROM",
    "ODD_LINES",
    "REGENERATE",
    "REGIMES",
    "RUN_SPREAD_700",
    "SHEARED",
    "STALL",
    "STUDY_SESSIONS",
    "Campaign",
    "SynthSession",
    "campaign",
    "generic_design",
    "readme_text",
    "run_lines",
    "study_campaign",
    "study_design",
    "true_rpm",
]
