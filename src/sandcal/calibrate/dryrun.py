"""The dry run: the simulations a calibration would start with, their cost,
and the table ``sandcal calibrate --dry-run`` prints."""

from __future__ import annotations

from .dem_slopes import POLISH_ROUNDS
from .runner import RunCache, make_params, run_key
from .search import Theta, plan_phases, solve
from .settings import Settings
from .targets import select_targets

POLISH_PHASES = ("dem slopes", "dem slopes", "dem polish")  # one polish round of a point


def plan(
    targets,
    sim,
    *,
    points=None,
    moistures=None,
    masses=None,
    cache=None,
    settings: Settings | None = None,
):
    """The simulations a calibration would start with, and an estimate of the rest.

    Returns a list of dicts (phase, params, cached, cost_s) for the first
    phase, whose inputs are known before any run, and for the later phases one
    row per target point at the starting drive (their drive is decided by the
    earlier runs, so these are estimates of count and cost). With
    ``settings.verify_rounds`` each round adds one row per point with sand
    (the most it runs: a round that converges is the last), and with
    ``settings.verify_seeds`` > 1 the further beds of the points whose
    *measured* rpm lies in the contact band ``settings.seed_band`` (the
    calibration decides by its surrogate, which aims at the measured values);
    with ``settings.dem_errors`` and ``settings.dem_polish`` the DEM
    slopes' and the polish's runs are added.
    """
    settings = settings or Settings()
    if not isinstance(cache, RunCache):
        cache = RunCache(cache)
    problem = select_targets(targets, points, moistures, masses, min_se=settings.min_target_se)
    ident = sim.identity()
    theta = solve(problem, None, {}, problem.base, {}, settings, None, set())
    rows = []
    seen = set()
    for name, keys, _explore, _wet in plan_phases(problem):
        for key in keys:
            ident_key = (0.0 if key[1] == 0 else key[0], key[1], key[2])
            if ident_key in seen:  # a later phase re-runs a point only if it drifted
                continue
            seen.add(ident_key)
            row = _row(name, key, settings.seed, theta, sim, settings)
            row["exact"] = name.startswith("stage 2 explore")
            row["cached"] = row["exact"] and run_key(row["params"], ident) in cache
            rows.append(row)
    rows += _verification_rows(problem, theta, sim, settings)
    rows += _slope_rows(problem, theta, sim, settings)
    return rows


def plan_multifidelity(
    targets,
    sim,
    coarse_sim,
    *,
    points=None,
    moistures=None,
    masses=None,
    cache=None,
    settings: Settings,
    coarse_settings: Settings,
    coarse_calibration=None,
):
    """The dry run of a multi-fidelity calibration
    (:func:`sandcal.calibrate.multifidelity.multifidelity`): the coarse
    calibration's simulations, then the fine ones of *sim*.

    The coarse rows are :func:`plan` of *coarse_sim*, or, where the coarse
    calibration has finished before (*coarse_calibration*, its
    ``calibration_<coarse>.nc``), its own simulations, each cached or not by
    its key: a finished coarse calibration replays from the cache at no cost.
    The fine rows are one run per moisture and mass at the middle point
    (:func:`~sandcal.calibrate.multifidelity.correction_points`): at the
    coarse answer where it is known (exact rows, cached or not), else
    estimates at the starting drive; then estimated "fine check" rows up to
    the fine budget ``settings.max_runs`` (``--fine-runs``), the most a
    calibration runs (a budget below the corrections runs the first ones, as
    the runner does; cached runs do not count, so after a finished
    multi-fidelity calibration its checks are planned again: a rerun replays
    them and may go on with up to that many more). Every row names its preset
    (``row["preset"]``), and the fine rows carry the budget
    (``row["fine_budget"]``)."""
    from .multifidelity import correction_points

    if not isinstance(cache, RunCache):
        cache = RunCache(cache)
    c_name = coarse_sim.identity().get("preset", "coarse")
    f_name = sim.identity().get("preset", "fine")
    if coarse_calibration is not None:
        rows = _replay_rows(coarse_calibration, cache, coarse_sim)
        theta = theta_of(coarse_calibration)
    else:
        rows = plan(
            targets,
            coarse_sim,
            points=points,
            moistures=moistures,
            masses=masses,
            cache=cache,
            settings=coarse_settings,
        )
        theta = None
    for r in rows:
        r["phase"], r["preset"] = f"{c_name}: {r['phase']}", c_name
    problem = select_targets(targets, points, moistures, masses, min_se=settings.min_target_se)
    start = solve(problem, None, {}, problem.base, {}, settings, None, set())
    ident = sim.identity()

    def fine_row(phase, key):
        """A fine run at *key*: at the coarse answer where it is known (where
        the calibration runs its corrections and checks), else at the start."""
        row = _row(f"{f_name}: {phase}", key, settings.seed, start, sim, settings)
        if theta is not None:
            row["params"] = theta.params(*key, settings.seed, *settings.run_inputs(key[0]))
            row["cost_s"] = float(sim.estimate_cost(row["params"]))
        return row

    keys = correction_points(problem)
    fine, n_new = [], 0
    for key in keys:
        row = fine_row("fine correction", key)
        if theta is not None:  # exact: the calibration's own first fine runs
            row["exact"] = True
            row["cached"] = run_key(row["params"], ident) in cache
        if row["cached"] or n_new < settings.max_runs:  # the runner's cut at the budget
            fine.append(row)
            n_new += not row["cached"]
    n_checks = max(0, settings.max_runs - n_new) if keys else 0
    for i in range(n_checks):  # the drifted points are not known before the runs
        fine.append(fine_row("fine check", keys[i % len(keys)]))
    for r in fine:
        r["preset"], r["fine_budget"] = f_name, settings.max_runs
    return rows + fine


def theta_of(cal) -> Theta:
    """The answer of a calibration Dataset (``calibration.nc``) as a
    :class:`~sandcal.calibrate.search.Theta`: the drive per point, the CED per
    moisture and the calibrated bulk densities."""
    pts = [float(p) for p in cal["point"].values]
    moist = [float(m) for m in cal["moisture"].values]
    bulk = {}
    if "bulk_density_calibrated" in cal:
        for m, on, v in zip(
            moist, cal["bulk_density_calibrated"].values, cal["bulk_density"].values, strict=True
        ):
            if int(on):
                bulk[m] = float(v)
    return Theta(
        t_stall=dict(zip(pts, map(float, cal["t_stall"].values), strict=True)),
        period=dict(zip(pts, map(float, cal["period"].values), strict=True)),
        ced=dict(zip(moist, map(float, cal["ced"].values), strict=True)),
        bulk=bulk,
    )


def _replay_rows(cal, cache: RunCache, sim) -> list[dict]:
    """One row per simulation of the finished calibration *cal*: cached where
    the cache holds its key (then it costs nothing), else *sim*'s estimate."""
    rows = []
    for i, key in enumerate(cal["sim_key"].values):
        tag = str(cal["sim_targets"].values[i]).split(";")[0]  # "moisture:mass:point"
        moisture, _m, point = (float(x) for x in tag.split(":")) if tag else (0.0, 0.0, 0.0)
        v = {n: float(cal[f"sim_{n}"].values[i]) for n in ("mass", "ced", "period", "t_stall")}
        prm = make_params(
            v["mass"],
            v["ced"],
            v["period"],
            v["t_stall"],
            int(cal["sim_seed"].values[i]),
            float(cal["sim_dt_scale"].values[i]),
            bulk_density=float(cal["sim_bulk_density"].values[i]),
        )
        cached = str(key) in cache
        rows.append(
            {
                "phase": "replay",
                "moisture": moisture,
                "mass": v["mass"],
                "point": point,
                "params": prm,
                "exact": True,
                "cached": cached,
                "cost_s": 0.0 if cached else float(sim.estimate_cost(prm)),
            }
        )
    return rows


def _row(phase, key, seed, theta, sim, settings: Settings) -> dict:
    """One planned simulation of target *key* (moisture, mass, point) at the
    starting drive *theta*, bed *seed*: an estimate, not exact, not cached."""
    moisture, mass, point = key
    prm = make_params(
        mass,
        0.0 if moisture == 0 else 5000.0,
        theta.period[point],
        theta.t_stall[point],
        seed,
        bulk_density=settings.bed_density(moisture, mass, settings.bulk_for(moisture)),
        sand=settings.sand_for(moisture),
    )
    return {
        "phase": phase,
        "moisture": moisture,
        "mass": mass,
        "point": point,
        "params": prm,
        "exact": False,
        "cached": False,
        "cost_s": float(sim.estimate_cost(prm)),
    }


def _verification_rows(problem, theta, sim, settings: Settings) -> list[dict]:
    """Estimated rows of the verification rounds (see :func:`plan`)."""
    rows = []
    for rnd in range(1, settings.verify_rounds + 1):
        for t in problem.targets:
            if t.mass <= 0:
                continue
            free = problem.base.get(t.point, 0.0)
            beds = settings.verify_seeds if settings.in_seed_band(t.rpm, free) else 1
            key = (t.moisture, t.mass, t.point)
            for b in range(beds):
                phase = f"verify {rnd}" if b == 0 else f"verify {rnd} bed {b + 1}"
                rows.append(_row(phase, key, settings.seed + b, theta, sim, settings))
    return rows


def _slope_rows(problem, theta, sim, settings: Settings) -> list[dict]:
    """Estimated rows of the DEM slopes (``Settings.dem_errors``): two runs
    per moist point with sand whose bulk density is not calibrated; with
    ``Settings.dem_polish``, two per moist point with sand and one more at
    the polished CED, for each of the polish's rounds at most, and the
    further beds of the points in contact (the verification's rule,
    :func:`.dem_slopes.polish_beds`) (:mod:`.dem_slopes`)."""
    rows = []
    for t in problem.targets:
        if t.mass <= 0 or t.moisture <= 0:
            continue
        key = (t.moisture, t.mass, t.point)
        if settings.dem_polish:  # every round at most (dem_slopes.POLISH_ROUNDS)
            phases = POLISH_PHASES * POLISH_ROUNDS
            if settings.in_seed_band(t.rpm, problem.base.get(t.point, 0.0)):
                rows += [_row(f"dem polish bed {b + 1}", key, settings.seed + b, theta, sim,
                              settings) for b in range(1, settings.verify_seeds)]  # fmt: skip
        elif settings.dem_errors and not settings.bulk_calibrated(t.moisture):
            phases = POLISH_PHASES[:2]
        else:
            phases = ()
        rows += [_row(ph, key, settings.seed, theta, sim, settings) for ph in phases]
    return rows


def plan_table(rows: list[dict], workers: int = 1) -> str:
    """The plan of :func:`plan` as text: one line per simulation, then the total cost."""
    lines = [
        f"{'phase':<22} {'moist %':>7} {'mass kg':>7} {'point':>6} {'period s':>9} "
        f"{'T_stall':>8} {'cost s':>8}  status"
    ]
    for r in rows:
        prm = r["params"]
        status = "cached" if r["cached"] else ("planned" if r["exact"] else "estimate")
        lines.append(
            f"{r['phase']:<22} {r['moisture']:7g} {r['mass']:7g} {r['point']:6g} "
            f"{prm.period:9.4f} {prm.t_stall:8.3f} {r['cost_s']:8.1f}  {status}"
        )
    todo = [r for r in rows if not r["cached"]]
    total = sum(r["cost_s"] for r in todo)
    lines.append(
        f"{len(rows)} target simulations ({len(rows) - len(todo)} cached), plus a seed "
        f"replicate and a few refinements (the verification rows are the most it "
        f"runs: a round that converges is the last); estimated cost {total:.0f} s "
        f"({total / 3600:.2f} h) at {workers} worker(s): "
        f"{total / max(workers, 1) / 3600:.2f} h wall"
    )
    for name in dict.fromkeys(r["preset"] for r in rows if "preset" in r):
        sub = [r for r in rows if r.get("preset") == name]
        cost = sum(r["cost_s"] for r in sub if not r["cached"])
        budget = next((r["fine_budget"] for r in sub if "fine_budget" in r), None)
        cap = f", at most {budget} new (--fine-runs)" if budget is not None else ""
        lines.append(
            f"  {name}: {len(sub)} simulations ({sum(r['cached'] for r in sub)} cached{cap}), "
            f"estimated {cost:.0f} s ({cost / 3600:.2f} h) at 1 worker"
        )
    return "\n".join(lines)
