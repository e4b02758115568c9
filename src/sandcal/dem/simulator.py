"""The LAMMPS simulator behind the :class:`sandcal.seam.Simulate` seam.

``Simulator(preset, ...)(SimParams) -> SimResult`` fills (or reuses) a settled
bed, renders ``templates/run.in`` with the run's numbers, runs it with
``mpirun -np N lmp`` in a subprocess, turns the ``fix ave/time`` output into a
netCDF time series and applies the steady-state rule (:mod:`.steady`).

``Simulator.run_stages([SimParams, ...])`` runs the lab's protocol as one run:
one bed stepped through several drives in order, one ``run`` per stage
(:mod:`.stages`). A single run is a staged run of one stage. Every stage saves
its end state; ``SimParams.start`` starts a run from one (a warm start).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import time
from dataclasses import replace
from pathlib import Path

from ..io.atomic import write_netcdf_atomic, write_text_atomic
from ..io.lammps import read_ave_time
from ..progress import progress
from ..seam import SimParams, SimResult
from . import config as cf
from . import deck, engine
from . import result as rs
from . import stages as sg
from .bed import Beds
from .result import FillFailed, series_dataset
from .steady import SteadyRule

log = logging.getLogger(__name__)

__all__ = ["Simulator", "series_dataset"]


class Simulator(Beds):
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
        self.body = cf.impeller_body(self.spheres, self.rho_imp)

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
        return self.run_stages([params])[0]

    def run_stages(self, params: list[SimParams]) -> list[SimResult]:
        """Run the lab's protocol on one bed: the drives of *params* in order.

        Stage 1 starts from ``params[0].start`` (``""``: from rest in the
        settled bed); stage k > 1 from the end state of stage k - 1. Returns
        one result per stage attempted: all ``"ok"`` but possibly the last
        (``"failed"`` or ``"interrupted"``); stages after a failed or
        interrupted one are left out. Each ok stage names its end state
        (``extra["end_state"]``) and its start (``extra["start"]``); its
        ``workdir`` is ``runs/<end_state>/``, the folder a single run with
        those params (and that start) would have.

        Raises
        ------
        ValueError
            When the stages are not all on one bed (see :func:`.stages.check_chain`).
        """
        params = sg.check_chain(params)
        t0 = time.perf_counter()
        key, stages = sg.plan(params, self.identity(), self.workdir / "runs")
        rundir = self.workdir / "runs" / key
        for folder in {rundir, *(st.folder for st in stages)}:
            folder.mkdir(parents=True, exist_ok=True)
        try:
            results = self._run(stages, rundir)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # a bug or IO problem must not look like a result
            log.exception("DEM run failed in %s", rundir)
            results = [SimResult(status="failed", reason=f"{type(exc).__name__}: {exc}")]
        wall = time.perf_counter() - t0
        shares = _shares([r.extra.get("lammps_wall_s", 0.0) for r in results])
        for st, res, share in zip(stages, results, shares, strict=False):
            res.workdir = str(st.folder)
            res.wall_s = wall * share
            if len(stages) > 1:
                res.extra["staged_run"] = str(rundir)
            text = json.dumps(rs.jsonable(res.as_dict()), indent=1)
            write_text_atomic(st.folder / "result.json", text)
        return results

    def has_state(self, state: str) -> bool:
        """Whether the end state *state* (an id from ``extra["end_state"]``) is here."""
        if not sg.valid_id(state):
            return False
        folder = self.workdir / "runs" / state
        need = ["end.restart", "state.json"]
        need += ["end.restart.rigid"] if self.cfg["numerics"]["hold_axis"] else []
        return all((folder / n).exists() for n in need)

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

    def _write_contact(self, folder: Path, ced: float) -> None:
        """``contact.in`` (and ``cohesion.table`` where the sand is cohesive)."""
        r, reach = self.cfg["sand"]["radius"], self.cfg["sand"]["cohesion_reach"]
        text = deck.contact_deck(r, ced > 0, self.cfg["numerics"]["neighbor"], reach)
        write_text_atomic(folder / "contact.in", text)
        if ced > 0:
            table = deck.cohesion_table(1.0, r, r, reach=reach)
            write_text_atomic(folder / "cohesion.table", table)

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
            "se_target": rule.se_target,
            "se_inflation": rule.se_inflation,
            "t_check": self.deck_t_check(params),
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

    def rule(self, params: SimParams, warm: bool | None = None) -> SteadyRule:
        """The steady-state rule with batches rounded to whole samples, as in the deck.

        A warm start (*warm*, default ``bool(params.start)``) discards only
        ``steady.t_discard_warm`` before the window test (see :mod:`.steady`)."""
        dt, _ = cf.timestep(self.cfg, params.dt_scale)
        num, st = self.cfg["numerics"], self.cfg["steady"]
        sample = num["sample_steps"] or max(1, round(num["series_interval"] / dt))
        if sample >= 10:
            sample = 5 * math.ceil(sample / 5)
        batch = sample * max(1, round(st["batch"] / dt / sample)) * dt
        base = SteadyRule.from_config(self.cfg)
        warm = bool(params.start) if warm is None else warm
        t_discard = st["t_discard_warm"] if warm else st["t_discard"]
        return replace(base, t_discard=t_discard, batch=batch)

    def deck_t_check(self, params: SimParams, warm: bool | None = None) -> float:
        """The rule's ``t_check`` as the deck gets it: half a step early. The
        deck compares it with ``step * dt``, and printed to 10 digits it may
        round up past the step that ends the 2W-th batch, which put LAMMPS's
        first test a batch after the Python rule's; so both test that step first."""
        return self.rule(params, warm).t_check - 0.5 * cf.timestep(self.cfg, params.dt_scale)[0]

    def _start_state(self, params: SimParams) -> tuple[Path, dict]:
        """The restart a run starts from: the settled bed, or the saved end
        state ``params.start`` when it is of this bed (else :class:`StartStateError`)."""
        if not params.start:
            return self.ensure_bed(params)
        if not self.has_state(params.start):
            raise StartStateError(f"start state {params.start!r} not found in {self.workdir}")
        folder = self.workdir / "runs" / params.start
        state = json.loads((folder / "state.json").read_text())
        if state["bed"] != self._bed_key(params):
            raise StartStateError(
                f"start state {params.start} is of another bed "
                f"(mass, CED, bulk density or seed differ: {state['params']})"
            )
        return folder / "end.restart", state["meta"]

    def _stage_values(self, st: sg.Stage, rundir: Path) -> dict:
        """The ``variable`` lines of one stage in the deck, and its comment (the
        end state's path is relative to the deck's folder *rundir*)."""
        p = st.params
        return {
            "stage": st.index,
            "T_stall": float(p.t_stall),
            "w0": 2 * math.pi / p.period,
            "t_check": self.deck_t_check(p, warm=st.warm),
            "n_max": self.run_values(p)["n_max"],
            "state_out": os.path.relpath(st.folder / "end.restart.tmp", rundir),
            "period": p.period,
            "warm": st.warm,
        }

    def _write_deck(self, rundir: Path, values: dict, plan: list[dict]) -> None:
        c = self.cfg
        dumps = deck.dumps_block(int(c["numerics"]["dump_every"]))
        images = deck.image_blocks(int(c["numerics"]["image_every"]), c["numerics"]["image_final"])
        freeze = deck.freeze_block(self.freeze_level())
        head = deck.header({k: v for k, v in values.items() if k not in STAGE_VARS})
        text = deck.render(
            "run.in",
            header=head,
            infile=" infile ${rigid_file}" if "rigid_file" in values else "",
            atoms=deck.atoms_block(bool(c["numerics"]["stable_contacts"])),
            dumps=dumps,
            freeze=freeze,
            stages=deck.stages_block(plan),
            **images,
        )
        self._write_contact(rundir, values["CED"])
        for name in ("stage.in", "precision.in"):
            write_text_atomic(rundir / name, deck.template_text(name))
        write_text_atomic(rundir / "run.in", text)

    def _run(self, stages: list[sg.Stage], rundir: Path) -> list[SimResult]:
        c = self.cfg
        first = stages[0].params
        _, frac = cf.timestep(c, first.dt_scale)
        if frac > c["numerics"]["dt_warn_fraction"] * (1 + 1e-9):  # not at the limit itself
            log.warning(
                "time step is %.0f %% of the Rayleigh time (above %.0f %%): expect a blow-up",
                100 * frac,
                100 * c["numerics"]["dt_warn_fraction"],
            )
        depth = cf.bed_depth(first.mass, c, first.bulk_density)
        if depth > c["impeller"]["clearance"]:
            log.info("bed depth ~%.1f mm: the paddle sits in the sand", 1e3 * depth)
        if cf.n_particles(first.mass, c, first.bulk_density) == 0 and first.mass > 0:
            log.warning("mass %.3g kg is less than half a particle: empty drum", first.mass)
        try:
            start, meta = self._start_state(first)
        except FillFailed as exc:
            status = "interrupted" if exc.interrupted else "failed"
            return [SimResult(status=status, reason=exc.reason, log_tail=exc.tail)]
        except StartStateError as exc:
            return [SimResult(status="failed", reason=str(exc))]

        values = self.run_values(first)
        values["bed_file"] = str(start.resolve())
        if self.cfg["numerics"]["hold_axis"]:  # the body's mass properties (deck.rigid_infile)
            rigid = start.with_name("end.restart.rigid") if first.start else None
            text = rigid.read_text() if rigid else deck.rigid_infile(self.body)
            write_text_atomic(rundir / "impeller.rigid", text)
            values["rigid_file"] = "impeller.rigid"
        plan = [self._stage_values(st, rundir) for st in stages]
        self._write_deck(rundir, values, plan)
        stale = [rundir / n for n in ("series.dat", "log.lammps", "series.nc", "snapshot.jpg")]
        for st in stages:
            stale += [
                st.folder / n for n in ("series.nc", "end.restart.tmp", "end.restart.tmp.rigid")
            ]
        for path in stale:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()

        n_max = values["n_max"] * len(stages)
        est = sum(self.estimate_cost(st.params) for st in stages)
        log.info(
            "DEM run %s: %d particles + %d impeller spheres, %d stage(s) (%s), up to %d steps "
            "(%.2f s), dt %.3g s (%.0f %% T_R), estimated <= %.0f s",
            rundir.name,
            meta["n_sand"],
            len(self.spheres),
            len(stages),
            "warm start" if first.start else "from rest",
            n_max,
            n_max * values["dt"],
            values["dt"],
            100 * frac,
            est,
        )
        timeout = self.timeout_s or 20 * est + 60
        bar = progress(total=n_max, desc=f"DEM m={first.mass:g} kg", unit="step")

        def on_step(step: int) -> None:
            bar.update(max(0, step - bar.n))

        try:
            done = engine.run_lammps(
                "run.in", rundir, ranks=self.mpi_ranks, timeout_s=timeout, on_step=on_step
            )
        finally:
            bar.close()
        return self._collect(stages, rundir, values, done, meta)

    def _collect(self, stages, rundir, values, done, meta) -> list[SimResult]:
        """One result per stage attempted, from the run's log and series (see
        :meth:`run_stages`); keeps each finished stage's end state."""
        logtext = rs.read_text(rundir / "log.lammps")
        base = {"n_atoms": meta["n_sand"] + len(self.spheres), "log_tail": ""}
        tail = "\n".join(done.tail[-40:])
        spans = sg.finished_stages(logtext)
        names, data = read_ave_time(rundir / "series.dat") if spans else ([], None)
        if len(stages) > 1 and spans and data.shape[0]:
            write_netcdf_atomic(series_dataset(names, data, values["dt"]), rundir / "series.nc")
        loops = rs.loop_times(logtext)
        shares = _shares(loops[: len(spans)]) if len(spans) == len(stages) else [1.0] * len(spans)
        results: list[SimResult] = []
        for st, span, share in zip(stages, spans, shares, strict=False):
            rows = rs.stage_rows(names, data, span)
            w0 = 2 * math.pi / st.params.period
            bad = "run wrote no time series" if rows.shape[0] == 0 else None
            bad = bad or rs.bad_series(rows, rows[:, names.index("rpm")], w0)
            if bad:
                results.append(
                    SimResult(
                        status="failed", reason=bad, n_steps=span.last, **{**base, "log_tail": tail}
                    )
                )
                break
            ds = series_dataset(names, rows, values["dt"], first_step=span.first)
            rule = self.rule(st.params, warm=st.warm)
            extra = {
                "dt": values["dt"],
                "dt_fraction": values["dt_fraction"],
                "halted_early": span.last - span.first < values["n_max"],
                "lammps_steady": span.steady,
                "n_sand": meta["n_sand"],
                "bed_mass": meta["mass"],
                "fill_wall_s": meta["wall_s"],
                "lammps_wall_s": done.wall_s * share,
                "inertia": self.inertia,
                "stage": st.index,
                "n_stages": len(stages),
                "start": st.params.start,
                "end_state": st.state,
                "t_discard": rule.t_discard,
            }
            res = rs.stage_result(ds, rule, span, {**base, "log_tail": tail, "extra": extra})
            ds.attrs.update(
                {
                    "params": json.dumps(st.params.as_dict()),
                    "identity": json.dumps(self.identity()),
                    "steady_rule": json.dumps(rule.__dict__),
                    "n_sand": meta["n_sand"],
                    "bed_mass": meta["mass"],
                }
            )
            write_netcdf_atomic(ds, st.folder / "series.nc")
            self._keep_state(st, meta)
            if not res.steady:
                log.warning(
                    "run %s, stage %d: no steady state by t = %.2f s",
                    rundir.name,
                    st.index,
                    res.extra["t_end"],
                )
            results.append(res)
        if len(results) == len(spans) < len(stages):  # a stage did not end: why
            status = "interrupted" if done.interrupted else "failed"
            why = rs.reason(done, logtext, "run" if len(stages) == 1 else f"stage {len(spans) + 1}")
            results.append(SimResult(status=status, reason=why, **{**base, "log_tail": tail}))
        elif "SANDCAL_RUN_DONE" not in logtext:
            log.warning("run %s: LAMMPS stopped after its last stage", rundir.name)
        for st in stages[len(results) :]:
            with contextlib.suppress(FileNotFoundError):
                (st.folder / "end.restart.tmp").unlink()
        return results

    def _keep_state(self, st: sg.Stage, meta: dict) -> None:
        """Keep a finished stage's end state as ``runs/<id>/end.restart``."""
        state = {"bed": self._bed_key(st.params), "meta": meta, "params": st.params.as_dict()}
        write_text_atomic(st.folder / "state.json", json.dumps(state, indent=1))
        os.replace(st.folder / "end.restart.tmp", st.folder / "end.restart")
        rigid = st.folder / "end.restart.tmp.rigid"  # the body's state (numerics.hold_axis)
        if rigid.exists():
            os.replace(rigid, st.folder / "end.restart.rigid")


#: drive and limits that each stage sets for itself (not in the deck's header)
STAGE_VARS = ("T_stall", "w0", "t_check", "n_max")


class StartStateError(Exception):
    """The start state of a warm start is missing or of another bed."""


def _shares(weights: list[float]) -> list[float]:
    """Fractions proportional to *weights* (equal shares when they sum to 0)."""
    total = sum(w for w in weights if w > 0)
    if total <= 0:
        return [1.0 / max(1, len(weights))] * len(weights)
    return [max(w, 0.0) / total for w in weights]
