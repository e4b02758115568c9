"""The settled beds of a :class:`~sandcal.dem.Simulator`: filled once, then reused.

A bed is one mass of sand (its sphere count and particle density from the
bulk density), one CED and one seed, poured around the parked impeller by
``templates/fill.in`` and settled; its restart is the start of every run from
rest on it. Beds live in ``<bed_cache>/<key>/`` keyed by everything that
makes them (:meth:`Beds._bed_key`).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import math
import os
from pathlib import Path

from ..io.atomic import write_text_atomic
from ..seam import SimParams
from . import config as cf
from . import deck, engine
from . import result as rs
from .result import FillFailed
from .stages import run_hash

log = logging.getLogger(__name__)


class Beds:
    """Bed cache and fill of the simulator (a mixin of :class:`~sandcal.dem.Simulator`,
    which provides ``cfg``, ``bed_cache``, ``spheres``, ``rho_imp``, ``mpi_ranks``,
    ``timeout_s``, ``estimate_cost``, ``_common_values`` and ``_write_contact``)."""

    def _fill_dt(self, params: SimParams) -> float:
        """The fill always runs at the preset's time step (``dt_scale`` applies to
        the run only), so a retry at a smaller step reuses the same bed."""
        return cf.timestep(self.cfg, 1.0)[0]

    def _bed_key(self, params: SimParams) -> str:
        c = self.cfg
        return run_hash(
            {
                "n_sand": cf.n_particles(params.mass, c, params.bulk_density),
                "rho_sand": cf.particle_density(c, params.bulk_density),
                "ced": params.ced,
                "seed": params.seed,
                "dt": self._fill_dt(params),
                "sections": {k: c[k] for k in ("sand", "drum", "impeller", "fill")},
                "code": deck.code_hash(),
                "lammps": engine.lammps_version(),
            }
        )

    def _bed_path(self, params: SimParams) -> Path:
        return self.bed_cache / self._bed_key(params) / "bed.restart"

    def ensure_bed(self, params: SimParams) -> tuple[Path, dict]:
        """Settled bed restart for *params*, filled once and then reused.

        The fill runs in ``beds/<key>/``; LAMMPS writes ``bed.restart.tmp``,
        which is renamed to ``bed.restart`` only after the fill succeeded, so a
        killed fill is never reused. A file lock keeps two processes from
        filling the same bed at once.
        """
        path = self._bed_path(params)
        folder = path.parent
        folder.mkdir(parents=True, exist_ok=True)
        with _locked(folder / "fill.lock"):
            if path.exists():
                meta = json.loads((folder / "bed.json").read_text())
                log.info("reusing settled bed %s (%d particles)", folder.name, meta["n_sand"])
                return path, meta
            return path, self._fill(params, folder)

    def _fill(self, params: SimParams, folder: Path) -> dict:
        c = self.cfg
        s, f, imp = c["sand"], c["fill"], c["impeller"]
        r = s["radius"]
        n_sand = cf.n_particles(params.mass, c, params.bulk_density)
        rho_p = cf.particle_density(c, params.bulk_density)
        dt = self._fill_dt(params)
        R = c["drum"]["diameter"] / 2.0
        r_core = imp["shaft_diameter"] / 2 + 1.05 * r
        r_out = pour_radius(R, r, f["pour_radius"])
        area = math.pi * (r_out**2 - r_core**2)
        z_lo = imp["clearance"] + imp["blade_height"] + imp["sphere_radius"] + 1.05 * r
        height = n_sand * 4 / 3 * math.pi * r**3 / (f["insert_fraction"] * area)
        z_hi = z_lo + max(height, 4 * r)
        # a second cloud above the first takes any spheres the first could not
        # place (random insertion gives up on the last few of a dense cloud)
        z_hi2 = z_hi + max(6 * r, 0.25 * height)
        box_z = max(c["drum"]["height"], z_hi2 + 0.05, z_lo + imp["shaft_length"] + 0.05)
        chunk = max(1, round(f["settle_chunk"] / dt))
        values = {
            **self._common_values(params.ced, dt),
            "n_sand": n_sand,
            "seed": int(params.seed) % 900_000_000 + 1,
            "d_sand": 2 * r,
            "rho_sand": rho_p,
            "rho_imp": self.rho_imp,
            "box_xy": R + 0.01,
            "box_z": box_z,
            "R_ins": r_out,
            "R_core": r_core,
            "z_ins_lo": z_lo,
            "z_ins_hi": z_hi,
            "z_ins_hi2": z_hi2,
            "d_overlap": 2.05 * r,
            "settle_steps": chunk,
            "settle_min": f["settle_min"],
            "settle_max": f["settle_max"],
            "settle_speed": f["settle_speed"],
            "thermo_every": chunk,
            "impeller_file": "impeller.in",
            "contact_file": "contact.in",
            "restart_out": "bed.restart.tmp",
        }
        write_text_atomic(folder / "impeller.in", deck.impeller_include(self.spheres))
        self._write_contact(folder, values["CED"])
        write_text_atomic(
            folder / "fill.in",
            deck.render(
                "fill.in",
                header=deck.header(values),
                atoms=deck.atoms_block(bool(self.cfg["numerics"]["stable_contacts"])),
                sort_once=deck.sort_once_block(
                    bool(self.cfg["numerics"]["stable_contacts"]) and bool(f["sort_bed"])
                ),
            ),
        )
        n_atoms = n_sand + len(self.spheres)
        log.info(
            "filling bed: %d sand spheres (%.3f kg), dt %.3g s, estimated %.0f s",
            n_sand,
            n_sand * cf.particle_mass(c, params.bulk_density),
            dt,
            n_atoms * 0.6 / dt / (c["numerics"]["throughput"] * self.mpi_ranks**0.9),
        )
        timeout = self.timeout_s or 20 * self.estimate_cost(params) + 60
        done = engine.run_lammps("fill.in", folder, ranks=self.mpi_ranks, timeout_s=timeout)
        text = rs.read_text(folder / "log.lammps")
        tmp = folder / "bed.restart.tmp"
        if done.timed_out or done.returncode != 0 or "SANDCAL_FILL_DONE" not in text:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            raise FillFailed(
                rs.reason(done, text, "fill"), "\n".join(done.tail[-40:]), done.interrupted
            )
        meta = {
            "n_sand": n_sand,
            "mass": n_sand * cf.particle_mass(c, params.bulk_density),
            "particle_density": rho_p,
            "bulk_density": cf.bulk_density(c, params.bulk_density),
            "wall_s": done.wall_s,
            "dt": dt,
            "log": rs.last_line(text, "SANDCAL_FILL_DONE"),
        }
        write_text_atomic(folder / "bed.json", json.dumps(meta, indent=1))
        os.replace(tmp, folder / "bed.restart")
        return meta


def pour_radius(drum_radius: float, r: float, pour: float) -> float:
    """Outer radius of the fill's insertion cloud [m]: the whole drum (clear of
    its wall by 1.05 r) for ``fill.pour_radius`` 0, else that radius, so the
    sand is poured over the middle of the drum, onto the paddle, as the study's
    deck did (``insert/stream`` from a 300 x 300 mm square above the paddle)."""
    whole = drum_radius - 1.05 * r
    if pour < 0:
        raise ValueError(f"fill.pour_radius must be >= 0, not {pour}")
    return whole if pour == 0 else min(pour, whole)


@contextlib.contextmanager
def _locked(path: Path):
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
