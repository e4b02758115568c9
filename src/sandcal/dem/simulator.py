"""The LAMMPS simulator behind the :class:`sandcal.seam.Simulate` seam.

``Simulator(preset, ...)(SimParams) -> SimResult`` fills (or reuses) a settled
bed, renders ``templates/run.in`` with the run's numbers, runs it with
``mpirun -np N lmp`` in a subprocess, turns the ``fix ave/time`` output into a
netCDF time series and applies the steady-state rule (:mod:`.steady`).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import xarray as xr

from ..io.atomic import write_netcdf_atomic, write_text_atomic
from ..io.lammps import read_ave_time
from ..progress import progress
from ..seam import SimParams, SimResult
from . import config as cf
from . import deck, engine
from .steady import SteadyRule, steady_state, window_stats

log = logging.getLogger(__name__)

SERIES_VARS = {
    # column in series.dat -> (netCDF name, units, long_name)
    "rpm": ("rpm", "1/min", "impeller shaft speed"),
    "T_motor": ("motor_torque", "N m", "air-motor torque on the shaft"),
    "T_sand": ("sand_torque", "N m", "resistance torque of the sand on the impeller"),
    "T_fric": ("friction_torque", "N m", "bearing friction torque"),
    "power": ("power", "W", "motor shaft power"),
    "ke": ("kinetic_energy", "J", "kinetic energy of sand and impeller"),
}


class Simulator:
    """Coupled DEM + rigid impeller model of the rig, run in LAMMPS.

    Parameters
    ----------
    preset : str
        ``"r3mm"`` (the study's 3 mm spheres; ``"report"`` is its old name),
        ``"fast"`` (coarse spheres, for
        calibration) or ``"smoke"`` (tiny, for tests).
    config : dict, str, Path or None
        Overrides of ``defaults.toml`` (nested dict or TOML file).
    workdir : path
        Folder for runs (``runs/<key>/``) and, unless *bed_cache* is given, the
        bed cache (``beds/<key>/``).
    mpi_ranks : int
        MPI ranks per LAMMPS run.
    timeout_s : float or None
        Wall-clock limit per LAMMPS subprocess [s]; default 20 x the estimate + 60 s.
    bed_cache : path or None
        Folder of settled beds shared between simulators.
    """

    def __init__(
        self,
        preset: str = "fast",
        config=None,
        workdir: str | os.PathLike = "dem-runs",
        mpi_ranks: int = 1,
        timeout_s: float | None = None,
        bed_cache: str | os.PathLike | None = None,
    ):
        self.preset = cf.PRESET_ALIASES.get(preset, preset)
        self.cfg = cf.resolve(preset, config)
        self.workdir = Path(workdir)
        self.mpi_ranks = int(mpi_ranks)
        self.timeout_s = timeout_s
        self.bed_cache = Path(bed_cache) if bed_cache is not None else self.workdir / "beds"
        self.spheres = cf.impeller_spheres(self.cfg)
        self.inertia = cf.impeller_inertia(self.cfg)
        self.rho_imp = cf.impeller_density(self.spheres, self.inertia)

    # --- the seam ------------------------------------------------------------
    def identity(self) -> dict:
        """Everything besides ``SimParams`` that determines a result."""
        return {
            "simulator": "sandcal.dem",
            "preset": self.preset,
            "config_hash": cf.config_hash(self.cfg),
            "lammps_version": engine.lammps_version(),
            "template_hash": deck.templates_hash(),
            "code_hash": deck.code_hash(),
        }

    def estimate_cost(self, params: SimParams) -> float:
        """Upper estimate of the wall time of one run [s]: the run to ``t_max``
        plus the bed fill when the bed is not cached yet."""
        dt, _ = cf.timestep(self.cfg, params.dt_scale)
        n_sand = cf.n_particles(params.mass, self.cfg, params.bulk_density)
        n_atoms = n_sand + len(self.spheres)
        rate = self.cfg["numerics"]["throughput"] * self.mpi_ranks**0.9
        cost = n_atoms * self.cfg["steady"]["t_max"] / dt / rate + 2.0
        if n_sand and not self._bed_path(params).exists():
            fill_t = max(self.cfg["fill"]["settle_min"], 0.6)
            cost += n_atoms * fill_t / self._fill_dt(params) / rate + 2.0
        return float(cost)

    def __call__(self, params: SimParams) -> SimResult:
        t0 = time.perf_counter()
        key = _hash({"params": params.as_dict(), "identity": self.identity()})
        rundir = self.workdir / "runs" / key
        rundir.mkdir(parents=True, exist_ok=True)
        try:
            res = self._run(params, rundir)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # a bug or IO problem must not look like a result
            log.exception("DEM run failed in %s", rundir)
            res = SimResult(status="failed", reason=f"{type(exc).__name__}: {exc}")
        res.workdir = str(rundir)
        res.wall_s = time.perf_counter() - t0
        write_text_atomic(rundir / "result.json", json.dumps(_jsonable(res.as_dict()), indent=1))
        return res

    # --- bed ------------------------------------------------------------------
    def _fill_dt(self, params: SimParams) -> float:
        """The fill always runs at the preset's time step (``dt_scale`` applies to
        the run only), so a retry at a smaller step reuses the same bed."""
        return cf.timestep(self.cfg, 1.0)[0]

    def _bed_key(self, params: SimParams) -> str:
        c = self.cfg
        return _hash(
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

    def _common_values(self, ced: float, dt: float) -> dict:
        c = self.cfg
        s = c["sand"]
        return {
            "E": s["youngs_modulus"],
            "nu": s["poisson_ratio"],
            "e_rest": s["restitution"],
            "mu_pp": s["friction"],
            "mu_pw": s["wall_friction"],
            "mu_roll": s["rolling_friction"],
            "k_roll": cf.rolling_stiffness(
                s["radius"],
                s["youngs_modulus"],
                s["poisson_ratio"],
                s["rolling_overlap_ratio"] * s["radius"],
            ),
            "CED": float(ced),
            "ced_scale": cf.cohesion_scale(c),
            "R_drum": c["drum"]["diameter"] / 2.0,
            "skin": c["numerics"]["skin_factor"] * s["radius"],
            "dt": dt,
        }

    def _write_contact(self, folder: Path) -> None:
        r = self.cfg["sand"]["radius"]
        blocks = deck.pair_blocks("cohesion.table", 2 * r)
        write_text_atomic(folder / "contact.in", deck.render("contact.in", **blocks))
        write_text_atomic(folder / "cohesion.table", deck.cohesion_table(1.0, r, r))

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
        area = math.pi * ((R - 1.05 * r) ** 2 - r_core**2)
        z_lo = imp["clearance"] + imp["blade_height"] + imp["sphere_radius"] + 1.05 * r
        height = n_sand * 4 / 3 * math.pi * r**3 / (f["insert_fraction"] * area)
        z_hi = z_lo + max(height, 4 * r)
        box_z = max(c["drum"]["height"], z_hi + 0.05, z_lo + imp["shaft_length"] + 0.05)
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
            "R_ins": R - 1.05 * r,
            "R_core": r_core,
            "z_ins_lo": z_lo,
            "z_ins_hi": z_hi,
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
        self._write_contact(folder)
        write_text_atomic(folder / "fill.in", deck.render("fill.in", header=deck.header(values)))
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
        text = _read(folder / "log.lammps")
        tmp = folder / "bed.restart.tmp"
        if done.timed_out or done.returncode != 0 or "SANDCAL_FILL_DONE" not in text:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            raise _FillFailed(
                _reason(done, text, "fill"), "\n".join(done.tail[-40:]), done.interrupted
            )
        meta = {
            "n_sand": n_sand,
            "mass": n_sand * cf.particle_mass(c, params.bulk_density),
            "particle_density": rho_p,
            "bulk_density": cf.bulk_density(c, params.bulk_density),
            "wall_s": done.wall_s,
            "dt": dt,
            "log": _last_line(text, "SANDCAL_FILL_DONE"),
        }
        write_text_atomic(folder / "bed.json", json.dumps(meta, indent=1))
        os.replace(tmp, folder / "bed.restart")
        return meta

    # --- one run ---------------------------------------------------------------
    def run_values(self, params: SimParams) -> dict:
        """Numbers that go into the run deck's header."""
        c = self.cfg
        dt, frac = cf.timestep(c, params.dt_scale)
        num, st = c["numerics"], c["steady"]
        sample = num["sample_steps"] or max(1, round(num["series_interval"] / dt))
        if sample >= 10:
            sample = 5 * math.ceil(sample / 5)
        s_every = 5 if sample % 5 == 0 and sample >= 10 else 1
        batch = sample * max(1, round(st["batch"] / dt / sample))
        n_max = batch * max(1, math.ceil(st["t_max"] / dt / batch))
        rule = self.rule(params)
        w0 = 2 * math.pi / params.period
        return {
            **self._common_values(params.ced, dt),
            "T_stall": float(params.t_stall),
            "w0": w0,
            "c_fric": c["drive"]["friction_coefficient"],
            "k_hold": c["drive"]["hold_factor"] * self.inertia / dt,
            "sample": sample,
            "s_every": s_every,
            "s_repeat": sample // s_every,
            "batch": batch,
            "b_repeat": batch // s_every,
            "W": int(st["window"]),
            "W2": 2 * int(st["window"]),
            "k_se": st["k"],
            "rtol": st["rtol"],
            "atol": st["atol_rpm"],
            "t_check": rule.t_check,
            "n_max": n_max,
            "thermo_every": batch,
            "dt_fraction": frac,
            "series_file": "series.dat",
            "contact_file": "contact.in",
        }

    def freeze_level(self) -> float | None:
        """Height [m] below which sand centres are frozen; None when
        ``numerics.freeze_depth = 0``."""
        depth = self.cfg["numerics"]["freeze_depth"]
        if depth <= 0:
            return None
        return max(0.0, self.cfg["impeller"]["clearance"] - depth)

    def rule(self, params: SimParams) -> SteadyRule:
        """The steady-state rule with batches rounded to whole samples, as in the deck."""
        dt, _ = cf.timestep(self.cfg, params.dt_scale)
        num, st = self.cfg["numerics"], self.cfg["steady"]
        sample = num["sample_steps"] or max(1, round(num["series_interval"] / dt))
        if sample >= 10:
            sample = 5 * math.ceil(sample / 5)
        batch = sample * max(1, round(st["batch"] / dt / sample)) * dt
        base = SteadyRule.from_config(self.cfg)
        return SteadyRule(st["t_discard"], batch, base.window, base.k, base.rtol, base.atol)

    def _run(self, params: SimParams, rundir: Path) -> SimResult:
        c = self.cfg
        _, frac = cf.timestep(c, params.dt_scale)
        if frac > c["numerics"]["dt_warn_fraction"]:
            log.warning(
                "time step is %.0f %% of the Rayleigh time (above %.0f %%): expect a blow-up",
                100 * frac,
                100 * c["numerics"]["dt_warn_fraction"],
            )
        depth = cf.bed_depth(params.mass, c, params.bulk_density)
        if depth > c["impeller"]["clearance"]:
            log.info("bed depth ~%.1f mm: the paddle sits in the sand", 1e3 * depth)
        if cf.n_particles(params.mass, c, params.bulk_density) == 0 and params.mass > 0:
            log.warning("mass %.3g kg is less than half a particle: empty drum", params.mass)
        try:
            bed, meta = self.ensure_bed(params)
        except _FillFailed as exc:
            status = "interrupted" if exc.interrupted else "failed"
            return SimResult(status=status, reason=exc.reason, log_tail=exc.tail)

        values = self.run_values(params)
        values["bed_file"] = str(bed.resolve())
        self._write_contact(rundir)
        dumps = deck.dumps_block(int(c["numerics"]["dump_every"]))
        images = deck.image_blocks(int(c["numerics"]["image_every"]), c["numerics"]["image_final"])
        freeze = deck.freeze_block(self.freeze_level())
        text = deck.render(
            "run.in", header=deck.header(values), dumps=dumps, freeze=freeze, **images
        )
        write_text_atomic(rundir / "run.in", text)
        for stale in ("series.dat", "log.lammps", "series.nc", "snapshot.jpg"):
            with contextlib.suppress(FileNotFoundError):
                (rundir / stale).unlink()

        n_atoms = meta["n_sand"] + len(self.spheres)
        n_max = values["n_max"]
        est = self.estimate_cost(params)
        log.info(
            "DEM run %s: %d particles + %d impeller spheres, up to %d steps (%.2f s), "
            "dt %.3g s (%.0f %% T_R), estimated <= %.0f s",
            rundir.name,
            meta["n_sand"],
            len(self.spheres),
            n_max,
            n_max * values["dt"],
            values["dt"],
            100 * frac,
            est,
        )
        timeout = self.timeout_s or 20 * est + 60
        bar = progress(total=n_max, desc=f"DEM m={params.mass:g} kg", unit="step")

        def on_step(step: int) -> None:
            bar.update(max(0, step - bar.n))

        try:
            done = engine.run_lammps(
                "run.in", rundir, ranks=self.mpi_ranks, timeout_s=timeout, on_step=on_step
            )
        finally:
            bar.close()
        return self._result(params, rundir, values, done, n_atoms, meta)

    def _result(self, params, rundir, values, done, n_atoms, meta) -> SimResult:
        logtext = _read(rundir / "log.lammps")
        tail = "\n".join(done.tail[-40:])
        base = {"n_atoms": n_atoms, "log_tail": tail}
        if done.interrupted:  # stopped from outside: not a result of the model
            return SimResult(status="interrupted", reason=_reason(done, logtext, "run"), **base)
        if done.timed_out or done.returncode != 0 or "SANDCAL_RUN_DONE" not in logtext:
            return SimResult(status="failed", reason=_reason(done, logtext, "run"), **base)
        names, data = read_ave_time(rundir / "series.dat")
        if data.shape[0] == 0:
            return SimResult(status="failed", reason="run wrote no time series", **base)
        ds = series_dataset(names, data, values["dt"])
        w0_rpm = values["w0"] * 60 / (2 * math.pi)
        rpm = ds["rpm"].values
        bad = None
        if not np.all(np.isfinite(data)):
            bad = "NaN or inf in the time series (numerical blow-up; time step too large?)"
        elif np.nanmax(np.abs(rpm)) > 1.5 * w0_rpm + 1.0:
            bad = (
                f"impeller at {np.nanmax(np.abs(rpm)):.0f} rpm, above the motor's free speed "
                f"{w0_rpm:.0f} rpm: energy not conserved (time step too large?)"
            )
        n_steps = int(data[-1, 0])
        if bad:
            return SimResult(status="failed", reason=bad, n_steps=n_steps, **base)

        rule = self.rule(params)
        t = ds["time"].values
        ss = steady_state(t, rpm, rule)
        torque = {}
        for var in ("sand_torque", "motor_torque", "friction_torque"):
            torque[var] = window_stats(t, ds[var].values, rule)
        ds.attrs.update(
            {
                "params": json.dumps(params.as_dict()),
                "identity": json.dumps(self.identity()),
                "steady": int(ss.steady),
                "steady_rpm": ss.mean,
                "steady_rpm_se": ss.se,
                "steady_rule": json.dumps(rule.__dict__),
                "n_sand": meta["n_sand"],
                "bed_mass": meta["mass"],
            }
        )
        write_netcdf_atomic(ds, rundir / "series.nc")
        halted = "Fix halt condition" in logtext
        if not ss.steady:
            log.warning("run %s did not reach a steady state by t = %.2f s", rundir.name, t[-1])
        return SimResult(
            status="ok",
            rpm=ss.mean,
            rpm_se=ss.se,
            steady=ss.steady,
            sand_torque=torque["sand_torque"][0],
            sand_torque_se=torque["sand_torque"][1],
            motor_torque=torque["motor_torque"][0],
            friction_torque=torque["friction_torque"][0],
            n_steps=n_steps,
            extra={
                "motor_torque_se": torque["motor_torque"][1],
                "dt": values["dt"],
                "dt_fraction": values["dt_fraction"],
                "t_end": float(t[-1]),
                "halted_early": halted,
                "n_sand": meta["n_sand"],
                "bed_mass": meta["mass"],
                "fill_wall_s": meta["wall_s"],
                "lammps_wall_s": done.wall_s,
                "inertia": self.inertia,
                "window_difference": ss.difference,
                "window_tolerance": ss.tolerance,
            },
            **base,
        )


def series_dataset(names: list[str], data: np.ndarray, dt: float) -> xr.Dataset:
    """Time series Dataset from the columns of ``series.dat``.

    Parameters
    ----------
    names : list of str
        Column names (``TimeStep`` first).
    data : ndarray
        Rows of ``series.dat``.
    dt : float
        Time step [s].
    """
    col = {n: i for i, n in enumerate(names)}
    time_s = data[:, col["TimeStep"]] * dt
    ds = xr.Dataset(
        coords={"time": ("time", time_s, {"units": "s", "long_name": "simulated time"})}
    )
    ds["step"] = (
        "time",
        data[:, col["TimeStep"]].astype(np.int64),
        {"units": "1", "long_name": "time step"},
    )
    for src, (name, units, long_name) in SERIES_VARS.items():
        ds[name] = ("time", data[:, col[src]], {"units": units, "long_name": long_name})
    return ds


class _FillFailed(Exception):
    def __init__(self, reason: str, tail: str, interrupted: bool = False):
        super().__init__(reason)
        self.reason, self.tail, self.interrupted = reason, tail, interrupted


def _reason(done: engine.Completed, text: str, what: str) -> str:
    if done.interrupted and not done.timed_out:
        name = signal.Signals(done.signal).name
        return f"{what}: LAMMPS stopped from outside by {name} (mpirun status {done.returncode})"
    for line in text.splitlines():
        if "SANDCAL_ERROR" in line and not line.lstrip().startswith(("print", "if", '"')):
            return line.split("SANDCAL_ERROR", 1)[1].strip()
    if done.timed_out:
        return f"{what}: LAMMPS timed out after {done.wall_s:.0f} s"
    errs = [ln for ln in (done.tail + text.splitlines()) if ln.lstrip().startswith("ERROR")]
    if errs and "table inner cutoff" in errs[0]:
        # two sand spheres closer than half a diameter (the cohesion table's
        # inner end): impossible in a sane run, so a blow-up
        return (
            f"{what}: sand spheres overlap by more than half a diameter "
            "(time step too large or a blow-up; LAMMPS: Pair distance < table inner cutoff)"
        )
    if errs:
        return f"{what}: {' '.join(errs[0].split()[:12])}"
    if done.returncode != 0:
        return f"{what}: LAMMPS exited with status {done.returncode}"
    return f"{what}: LAMMPS stopped before the end of the deck"


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except FileNotFoundError:
        return ""


def _last_line(text: str, marker: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.startswith(marker)]
    return lines[-1] if lines else ""


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = _jsonable(v)
        elif isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        elif isinstance(v, np.generic):
            out[k] = v.item()
        else:
            out[k] = v
    return out


@contextlib.contextmanager
def _locked(path: Path):
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
