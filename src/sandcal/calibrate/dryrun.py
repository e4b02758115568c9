"""The dry run: the simulations a calibration would start with, their cost,
and the table ``sandcal calibrate --dry-run`` prints."""

from __future__ import annotations

from .runner import RunCache, make_params, run_key
from .search import plan_phases, solve
from .settings import Settings
from .targets import select_targets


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
    calibration decides by its surrogate, which aims at the measured values).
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
        bulk_density=settings.bulk_for(moisture),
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
    lo, hi = settings.seed_band
    for rnd in range(1, settings.verify_rounds + 1):
        for t in problem.targets:
            if t.mass <= 0:
                continue
            free = problem.base.get(t.point, 0.0)
            beds = settings.verify_seeds if lo * free <= t.rpm <= hi * free else 1
            key = (t.moisture, t.mass, t.point)
            for b in range(beds):
                phase = f"verify {rnd}" if b == 0 else f"verify {rnd} bed {b + 1}"
                rows.append(_row(phase, key, settings.seed + b, theta, sim, settings))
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
    return "\n".join(lines)
