"""Neutral types at the seam between the calibration and the DEM model.

The calibration receives a ``simulate(params: SimParams) -> SimResult`` callable
and never imports :mod:`sandcal.dem`. The LAMMPS model (:class:`sandcal.dem.Simulator`)
and the analytic stand-in used in tests both implement this protocol.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Protocol


@dataclass(frozen=True)
class SimParams:
    """Inputs of one coupled impeller simulation.

    Parameters
    ----------
    mass : float
        Added mass of sand in the drum [kg]; 0 is the no-sand (initial-state) case.
    ced : float
        Cohesion energy density of the SJKR2 model [J/m^3].
    period : float
        Motor "period of rotation" [s]: the no-load speed is ``omega0 = 2*pi/period``.
    t_stall : float
        Motor stall torque at this air pressure [N m].
    seed : int
        Random seed of the bed filling (seed replicates measure DEM noise).
    dt_scale : float
        Multiplier on the preset's time step (a failed run is retried at 0.5;
        an interrupted one is not).
    bulk_density : float
        Bulk density of the sand in the drum [kg/m^3] (per moisture content:
        moist sand bulks); it sets the bed height ``m / (rho_bulk pi R^2)``.
        0 takes the simulator's default.
    start : str
        Saved end state of an earlier run on the same bed to start from (a
        warm start): the opaque id a simulator returns in
        ``SimResult.extra["end_state"]``, resolved inside that simulator's
        workdir. ``""`` (the default) starts from rest in the freshly settled
        bed. :meth:`as_dict` leaves it out when empty, so the cache keys of
        runs from rest are those they always had.
    sand : tuple
        This run's own sand contact settings over the simulator's: sorted
        ``(key, value)`` pairs of :data:`SAND_KEYS` (sliding, wall and rolling
        friction), e.g. ``(("rolling_friction", 0.02), ("wall_friction", 0.2))``:
        a contact law per moisture content (``sandcal calibrate
        --sand-contact``). ``()`` (the default) keeps the simulator's, and
        :meth:`as_dict` leaves it out, so the cache keys of such runs are those
        they always had.
    """

    mass: float
    ced: float
    period: float
    t_stall: float
    seed: int = 1
    dt_scale: float = 1.0
    bulk_density: float = 0.0
    start: str = ""
    sand: tuple = ()

    def __post_init__(self):
        # JSON (a run cache, a Dask worker) brings lists back: normalize
        object.__setattr__(self, "sand", sand_overrides(dict(self.sand)))

    def as_dict(self) -> dict:
        d = asdict(self)
        if not d["start"]:
            del d["start"]
        if not d["sand"]:
            del d["sand"]
        else:
            d["sand"] = [list(kv) for kv in self.sand]
        return d


#: The sand contact settings a run may set for itself (``SimParams.sand``):
#: keys of the ``[sand]`` table of ``sandcal/dem/defaults.toml``.
SAND_KEYS = ("friction", "wall_friction", "rolling_friction")


def sand_overrides(values: dict) -> tuple:
    """``SimParams.sand`` from a mapping of :data:`SAND_KEYS` to numbers: the
    pairs sorted by key, each value a finite float >= 0.

    Raises
    ------
    ValueError
        An unknown key, or a value that is not a finite number >= 0.
    """
    out = []
    for k, v in sorted(values.items()):
        if k not in SAND_KEYS:
            raise ValueError(f"not a sand contact setting: {k!r} (one of {', '.join(SAND_KEYS)})")
        v = float(v)
        if not (v >= 0.0 and v < float("inf")):
            raise ValueError(f"{k} must be a finite number >= 0, not {v}")
        out.append((k, v))
    return tuple(out)


@dataclass
class SimResult:
    """Steady state of one simulation.

    ``status`` is ``"ok"``, ``"failed"`` or ``"interrupted"``; a failed or
    interrupted result has a ``reason`` and ``log_tail`` and NaN numbers.

    * ``"failed"``: the model itself failed (lost atoms, NaN, a LAMMPS error,
      over-speed). It is a result: the run cache keeps it and the calibration
      retries it once at half the time step. A run without a steady state by
      ``t_max`` is a result of the model too (``"ok"`` with ``steady`` False).
    * ``"interrupted"``: the run was stopped from outside before it could end
      (its LAMMPS process killed by SIGKILL, SIGTERM, SIGINT or SIGHUP, the
      wall-clock limit of the call, a lost worker of a Dask cluster). It says
      nothing about the model: it is never cached nor retried at a smaller
      time step, and the next call runs it again as it was.

    ``rpm`` is the steady mean shaft speed [1/min] with standard error
    ``rpm_se``; ``sand_torque`` [N m] is the mean resistance torque of the sand
    on the impeller (positive when it opposes rotation).

    A simulator that saves end states puts the id of this run's end state in
    ``extra["end_state"]``: pass it as ``SimParams.start`` to start a later
    run from it (a warm start).
    """

    status: str
    rpm: float = float("nan")
    rpm_se: float = float("nan")
    steady: bool = False
    sand_torque: float = float("nan")
    sand_torque_se: float = float("nan")
    motor_torque: float = float("nan")
    friction_torque: float = float("nan")
    reason: str = ""
    log_tail: str = ""
    wall_s: float = float("nan")
    n_atoms: int = 0
    n_steps: int = 0
    workdir: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def interrupted(self) -> bool:
        """Stopped from outside: no result of the model (see the class notes)."""
        return self.status == "interrupted"

    def as_dict(self) -> dict:
        return asdict(self)


class Simulate(Protocol):
    """What the calibration needs from a simulator."""

    def __call__(self, params: SimParams) -> SimResult: ...

    def identity(self) -> dict:
        """Everything besides ``SimParams`` that determines a result (preset,
        geometry/config hash, engine version). Goes into the cache key."""
        ...

    def estimate_cost(self, params: SimParams) -> float:
        """Estimated wall time of one run [s]."""
        ...


class SimulateStages(Simulate, Protocol):
    """A simulator that also runs the lab's protocol as one run (optional).

    ``run_stages(params)`` steps one bed through the drives of *params* in
    order. All share every field but ``period``, ``t_stall`` and ``start``;
    ``params[0].start`` is where the first stage starts, and stage k > 0
    starts from the end of stage k - 1 (its ``start`` is ignored). It returns
    one result per stage that was attempted: all ``"ok"`` but possibly the
    last, which may be ``"failed"`` or ``"interrupted"``; stages after it are
    left out. Each ``"ok"`` result names its end state in
    ``extra["end_state"]`` and its start in ``extra["start"]``.
    """

    def run_stages(self, params: list[SimParams]) -> list[SimResult]: ...

    def has_state(self, state: str) -> bool:
        """Whether the end state *state* can be started from."""
        ...
