"""The lab's protocol as one run: stages, their end states and their ids.

In the lab the air pressure is stepped 0 -> 700 kPa with the sand in the
drum, so each pressure step starts from the flow of the step before. A
*staged run* does the same in one LAMMPS process: one bed, one ``run`` per
drive (period, T_stall) in the given order, each to its own steady state,
each writing its end state (``write_restart``).

End states are named by content. The end state of running ``params``
(whose ``start`` names the state it started from) has the id
:func:`state_id` ``(params, identity)``: the folder key a single run of
those params has. So stage k of a staged run and a single warm-started run
with ``start = <end state of stage k-1>`` have the same id, the same folder
``runs/<id>/`` and the same run-cache key: each can stand in for the other.
The folder holds ``end.restart`` (the state), ``state.json`` (which bed it
is of), ``series.nc`` and ``result.json`` of that stage.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path

from ..seam import SimParams

#: fields that may differ between the stages of one run (the drive)
STAGE_FIELDS = ("period", "t_stall", "start")

_ID_RE = re.compile(r"^[0-9a-f]{16}$")
_DONE_RE = re.compile(r"^SANDCAL_STAGE_DONE (\d+) from (\d+) to (\d+) steady (\S+)", re.M)


def run_hash(obj) -> str:
    """sha256 (16 hex digits) of a JSON-able object: the folder keys of runs."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def state_id(params: SimParams, identity: dict) -> str:
    """Id of the end state of a run of *params* (from ``params.start``): the
    run's folder key ``runs/<id>/``."""
    return run_hash({"params": params.as_dict(), "identity": identity})


def valid_id(state: str) -> bool:
    return bool(_ID_RE.match(state or ""))


def check_chain(params: list[SimParams]) -> list[SimParams]:
    """The stages of one staged run, validated: at least one, and all on one
    bed (equal in every field but the drive and ``start``)."""
    params = list(params)
    if not params:
        raise ValueError("a staged run needs at least one stage")
    ref = {k: v for k, v in params[0].as_dict().items() if k not in STAGE_FIELDS}
    for k, p in enumerate(params[1:], start=2):
        other = {k2: v for k2, v in p.as_dict().items() if k2 not in STAGE_FIELDS}
        if other != ref:
            diff = sorted(f for f in ref if ref[f] != other.get(f))
            raise ValueError(f"stage {k} is not on the bed of stage 1 (differs in {diff})")
    return params


@dataclass(frozen=True)
class Stage:
    """One stage of a staged run as it is planned before LAMMPS starts."""

    index: int  # 1-based
    params: SimParams  # with ``start`` = the state it starts from
    state: str  # id of its end state
    folder: Path  # runs/<state>/

    @property
    def warm(self) -> bool:
        return bool(self.params.start)


def plan(params: list[SimParams], identity: dict, runs: Path) -> tuple[str, list[Stage]]:
    """The stages of a staged run and the key of its deck folder.

    Stage 1 starts from ``params[0].start``; stage k > 1 from the end state of
    stage k - 1. The deck folder of a one-stage run is its stage's folder (a
    single run is a staged run of one stage); that of a longer run is keyed
    by all its stages.
    """
    stages = []
    start = params[0].start
    for k, p in enumerate(params, start=1):
        q = replace(p, start=start)
        sid = state_id(q, identity)
        stages.append(Stage(k, q, sid, runs / sid))
        start = sid
    if len(stages) == 1:
        return stages[0].state, stages
    key = run_hash({"stages": [s.params.as_dict() for s in stages], "identity": identity})
    return key, stages


@dataclass(frozen=True)
class Span:
    """Where one finished stage lies in the run: steps ``(first, last]``."""

    index: int
    first: int
    last: int
    steady: bool


def finished_stages(logtext: str) -> list[Span]:
    """The stages that ran to their end (``SANDCAL_STAGE_DONE`` lines of the log)."""
    return [
        Span(int(k), int(a), int(b), float(s) > 0.5) for k, a, b, s in _DONE_RE.findall(logtext)
    ]
