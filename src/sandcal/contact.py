"""A contact law per run: the sand settings of ``SimParams.sand``.

The calibration may give each moisture content its own sand contact law (its
own sliding, wall or rolling friction; ``sandcal calibrate --sand-contact``).
Such a run carries its settings in ``SimParams.sand``. :class:`SandVariants`
wraps a LAMMPS simulator and runs it: a run without them goes to the wrapped
simulator unchanged, one with them to a second simulator whose ``[sand]``
settings are the run's, sharing the same run and bed folders. Its run folders
and settled beds are its own (their keys hold its settings), and its cache
keys differ from the plain runs' because ``SimParams.sand`` is part of them.

This lives outside :mod:`sandcal.dem`, so the model-code hash and every cached
run without its own settings are what they were.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from .seam import SimParams, SimResult


class SandVariants:
    """The simulator protocol over *base*, routing ``SimParams.sand``.

    Parameters
    ----------
    base : simulator
        The simulator of the runs without their own sand settings; every other
        attribute (``preset``, ``cfg``, ``identity()``, ...) is its.
    make : callable
        ``make(overrides)`` -> a simulator whose ``[sand]`` settings are the
        preset's, the model configuration's and then *overrides* (a dict of
        :data:`~sandcal.seam.SAND_KEYS`), with *base*'s work folders.
    """

    def __init__(self, base, make: Callable[[dict], object]):
        self.base = base
        self._make = make
        self._variants: dict[tuple, object] = {}

    def __getattr__(self, name):
        if name in ("base", "_make", "_variants"):  # not set yet (unpickling)
            raise AttributeError(name)
        return getattr(self.base, name)

    def variant(self, sand: tuple):
        """The simulator of the runs whose ``SimParams.sand`` is *sand*."""
        if not sand:
            return self.base
        if sand not in self._variants:
            self._variants[sand] = self._make(dict(sand))
        return self._variants[sand]

    def _route(self, params: SimParams):
        return self.variant(params.sand), dataclasses.replace(params, sand=())

    def identity(self) -> dict:
        return self.base.identity()

    def __call__(self, params: SimParams) -> SimResult:
        sim, plain = self._route(params)
        return sim(plain)

    def run_stages(self, params: list[SimParams]) -> list[SimResult]:
        """The staged runs of one bed: every stage has the same sand settings."""
        kinds = {p.sand for p in params}
        if len(kinds) > 1:
            raise ValueError("the stages of one staged run differ in their sand settings")
        sim = self.variant(params[0].sand if params else ())
        return sim.run_stages([dataclasses.replace(p, sand=()) for p in params])

    def estimate_cost(self, params: SimParams) -> float:
        sim, plain = self._route(params)
        return sim.estimate_cost(plain)

    def has_state(self, state: str) -> bool:
        # a warm start names a run folder under the shared work folder
        return self.base.has_state(state)


def lammps_simulator(*, config: dict | None = None, **kwargs) -> SandVariants:
    """The LAMMPS model ``sandcal.dem.Simulator(config=config, **kwargs)`` in a
    :class:`SandVariants`, whose variants are the same model with a run's
    ``[sand]`` settings over *config*."""
    from .dem import Simulator

    def make(sand: dict | None = None):
        return Simulator(config=sand_config(config, sand) if sand else config, **kwargs)

    return SandVariants(make(), make)


def sand_config(config: dict | None, overrides: dict) -> dict:
    """A model configuration (nested dict of ``sandcal/dem/defaults.toml``
    keys) with ``[sand]`` *overrides* over it; *config* is not changed."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in (config or {}).items()}
    out["sand"] = dict(out.get("sand", {})) | {k: float(v) for k, v in overrides.items()}
    return out
