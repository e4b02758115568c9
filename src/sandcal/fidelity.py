"""The multi-fidelity calibration as a stage of the pipeline (``sandcal
calibrate --preset r3mm --coarse-preset fast``): its inputs, the run, and its
dry run.

The calibration itself is :mod:`sandcal.calibrate.multifidelity` (pure); this
module reads and writes the processed folder around it: the coarse
calibration is written as ``calibration_<coarse>.nc``, and the dry run reads
that file, where a coarse calibration has finished before, to plan the fine
runs at its answer instead of at a guess.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

log = logging.getLogger(__name__)


def coarse_path(processed, coarse: str) -> Path:
    """Where the coarse half of a multi-fidelity calibration is written."""
    return Path(processed) / f"calibration_{coarse}.nc"


def inputs(processed, kind, sim, settings, coarse: str, fine_runs: int, *, points, moistures, **kw):
    """The coarse simulator and settings and the fine settings of a
    multi-fidelity calibration with the fine simulator *sim* (of kind *kind*)
    and *settings*: ``(coarse_sim, coarse_settings, fine_settings)``. The fine
    settings cap the new fine runs at *fine_runs*. *kw* are the options of
    :func:`sandcal.pipeline._calibration_inputs` besides the preset.

    Raises
    ------
    InputError
        Not the DEM simulator, or a coarse preset that is the fine one.
    """
    from .errors import InputError
    from .pipeline import _calibration_inputs

    if kind != "dem":
        raise InputError(
            "a multi-fidelity calibration (--coarse-preset) needs the DEM simulator", value=kind
        )
    c_sim, _k, _t, c_settings = _calibration_inputs(
        processed, "dem", points=points, moistures=moistures, preset=coarse, **kw
    )
    if c_sim.preset == sim.preset:  # the simulator resolves aliases ("report" is "r3mm")
        raise InputError("--coarse-preset must differ from --preset", value=coarse)
    return c_sim, c_settings, replace(settings, max_runs=min(settings.max_runs, fine_runs))


def calibrate(processed, sim, targets, fine, coarse, c_sim, c_settings, labdata, common):
    """The coarse search (written as ``calibration_<coarse>.nc``), then the fine
    correction with the settings *fine*
    (:func:`sandcal.calibrate.multifidelity.multifidelity`)."""
    from .calibrate.calibration import search
    from .calibrate.multifidelity import multifidelity
    from .calibrate.result import assemble
    from .io.calibration import write_calibration
    from .io.labdata import study_if_present

    study = study_if_present(labdata)
    log.info("multi-fidelity: the %s calibration first", coarse)
    st, wall = search(targets, c_sim, settings=c_settings, **common)
    cds = assemble(st, wall, study)
    cds.attrs["command"] = (
        f"sandcal calibrate --preset {coarse} (the coarse half of a multi-fidelity calibration)"
    )
    write_calibration(cds, coarse_path(processed, coarse))
    return multifidelity(
        st,
        sim,
        cache=common["cache"],
        workers=common["workers"],
        client=common["client"],
        settings=fine,
        study=study,
        coarse_wall_s=wall,
    )


def plan(processed, sim, targets, fine, coarse, c_sim, c_settings, *, points, moistures, masses):
    """The dry run of a multi-fidelity calibration
    (:func:`sandcal.calibrate.dryrun.plan_multifidelity`), with the finished
    coarse calibration ``calibration_<coarse>.nc`` where there is one."""
    from .calibrate.dryrun import plan_multifidelity
    from .io.calibration import open_calibration

    path = coarse_path(processed, coarse)
    return plan_multifidelity(
        targets,
        sim,
        c_sim,
        points=points,
        moistures=moistures,
        masses=masses,
        cache=Path(processed) / "cache" / "runs",
        settings=fine,
        coarse_settings=c_settings,
        coarse_calibration=open_calibration(path) if path.exists() else None,
    )
