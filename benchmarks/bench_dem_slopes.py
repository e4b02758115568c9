"""The CED's error from the DEM's own slopes at a finished calibration's
answer, the bed height held at its answer (what ``--dem-errors`` with a
measured bulk density gives), on the lab's campaign.

    PYTHONPATH=src .venv/bin/python benchmarks/bench_dem_slopes.py P \\
        [--sand-contact CSV] [--verify-rounds 3] [--moistures 2] [--workers 2]

It replays the finished `fast` calibration in ``P`` (``P/cache``: its run
cache and beds) with no new run, then treats each chosen moisture's bulk
density as measured at the answer's value and runs the DEM slopes of
``sandcal.calibrate.dem_slopes`` there (two runs a point, cached in
``P/cache``, so a stopped benchmark resumes). Printed per moisture: the
answer's CED and its error as the calibration reported it (the surrogate's,
with the bulk density calibrated), the error from the DEM's slopes with the
bulk density held, and each point's slope. The two errors answer different
questions (the first counts the bed height's freedom, the second does not):
the second is what a measured bulk density would leave.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_surrogate as bsu  # noqa: E402


def held(st, moistures):
    """*st* with the bulk density at *moistures* fixed at the answer's (as
    ``--fixed-bulk-density`` with that value would run it)."""
    from sandcal.calibrate.surrogate import BULK_STEP

    th = st.theta
    fixed = {m: BULK_STEP * round(th.bulk[m] / BULK_STEP) for m in moistures if m in th.bulk}

    def drop(t):
        return replace(t, bulk={m: b for m, b in t.bulk.items() if m not in fixed})

    st.settings = replace(st.settings, bulk_density={**st.settings.bulk_density, **fixed})
    st.theta = drop(th)
    st.verified_at = {m: drop(t) for m, t in st.verified_at.items()}
    return fixed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("processed", type=Path)
    ap.add_argument("--sand-contact", default=None, help="the calibration's --sand-contact")
    ap.add_argument("--verify-rounds", type=int, default=3)
    ap.add_argument("--moistures", type=float, nargs="+", default=[2.0, 4.0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--polish",
        action="store_true",
        help="then move each CED to where the DEM's stencil runs fit best and run its points there",
    )
    ap.add_argument(
        "--polish-again",
        type=float,
        nargs="*",
        default=[],
        metavar="MOISTURE",
        help="with --polish: polish these moistures a second time, about the first polish's CED",
    )
    args = ap.parse_args(argv)
    from sandcal.calibrate.dem_slopes import run_slopes, slope_errors
    from sandcal.calibrate.uncertainty import honest_errors, parameter_errors

    st, _ = bsu.replay(args.processed, args.verify_rounds, args.sand_contact, beds=True)
    theta, se, chi = parameter_errors(st)
    # the errors today's calibrate reports: its 40 draws (the replay's library settings have 0)
    st.settings = replace(st.settings, error_draws=40)
    reported, _ = honest_errors(st, theta, se)
    fixed = held(st, args.moistures)
    st.wet_open &= set(args.moistures)
    st.runner.max_runs, st.runner.workers = 10**6, max(1, args.workers)
    rows = run_slopes(st)
    dem = slope_errors(st, rows, chi)
    print(f"DEM noise {st.sigma:.1f} rpm; {st.runner.n_new} new runs")
    for m in args.moistures:
        ced, e = theta.ced[m], dem.get(("ced", m), math.nan)
        print(
            f"{m:g} %: CED {ced:.0f} J/m^3, bulk density held at {fixed.get(m, math.nan):.0f} "
            f"kg/m^3 (reduced chi2 {chi.get(m, math.nan):.2f}); today's calibrate (bulk "
            f"calibrated, surrogate, 40 draws) ± {reported['ced', m]:.0f}; "
            f"DEM slopes (bulk held) ± {e:.0f} ({100 * e / ced:.0f} %)"
        )
        for g, q, s2 in rows.get(m, []):
            noise = 1e4 * st.sigma * q**0.5
            print(f"    slope {1e4 * g:7.1f} rpm per 10,000 J/m^3 (noise {noise:.1f}), "
                  f"point sd {s2**0.5:.1f} rpm")  # fmt: skip
    if args.polish:
        polish(st, args.moistures, args.polish_again)
    return 0


def _pooled_rpm(st, key):
    runs = st.seed_runs(key)[0]
    return sum(r.result.rpm for r in runs) / len(runs) if runs else math.nan


def polish(st, moistures, again=()):
    """``sandcal.calibrate.dem_slopes.polish`` at the held bed (``--dem-polish``):
    each moisture's CED moved to where its points' stencil runs, interpolated,
    fit best, its points run there (cached); printed: the fit before and
    after, per point of its profile, and over all points the table as
    ``calibrate`` would write it (each point's runs at the answer)."""
    from sandcal.calibrate import dem_slopes as ds

    targets = {(t.moisture, t.mass, t.point): t for t in st.problem.targets}
    model = {k: _pooled_rpm(st, k) for k in targets if k in st.active}
    _overall(model, targets, "the answer")
    profiles = {}
    moves = ds.polish(st, profiles)
    _print_moves(st, moistures, moves, profiles, model)
    if again:  # a second polish about the first's CED, at *again* only
        first, opened = dict(st.dem_polish), set(st.wet_open)
        st.dem_polish, st.wet_open = {}, opened & set(again)
        second, model = {}, {k: _pooled_rpm(st, k) for k in targets if k in st.active}
        moves = ds.polish(st, second)
        print("\nsecond polish:")
        _print_moves(st, sorted(st.wet_open), moves, second, model)
        st.dem_polish, st.wet_open = {**first, **moves}, opened
    # the table at the polished answer, as calibrate would write it
    model = {k: _pooled_rpm(st, k) for k in targets if k in st.active}
    _overall(model, targets, "polished")


def _print_moves(st, moistures, moves, profiles, model):
    from sandcal.calibrate import dem_slopes as ds

    for m in moistures:
        v = moves.get(m)
        if v is None:
            print(f"\n{m:g} %: not moved (the runs fit best at the answer, or a run is missing)")
            continue
        print(f"\n{m:g} %: the CED moved from {v['from']:.0f} to {v['to']:.0f} J/m^3, "
              f"{'kept' if v['kept'] else 'not kept'} (the stencil's runs, interpolated; "
              f"bulk density and drive held); chi-square of its runs {v['chi2_before']:.1f} "
              f"-> {v['chi2_after']:.1f}")  # fmt: skip
        print("    mass  point      lab   answer  interp.   at new   (rpm)")
        sums = {"answer": 0.0, "interp": 0.0, "new": 0.0}
        for key, xs, ys, y, _ in profiles[m]:
            th = st.verified_at.get(m, st.theta)
            new = replace(th, ced={**th.ced, m: v["to"]})
            rec = st.record_at(new.params(*key, st.settings.seed, *st.settings.run_inputs(m)))
            vals = {"answer": model[key], "interp": ds.interpolate(xs, ys, v["to"]),
                    "new": rec.result.rpm}  # fmt: skip
            for k, x in vals.items():
                sums[k] += (x - y) ** 2
            print(f"    {key[1]:4g} {key[2]:6g} {y:8.1f} {vals['answer']:8.1f} "
                  f"{vals['interp']:8.1f} {vals['new']:8.1f}")  # fmt: skip
        rms = [math.sqrt(x / len(profiles[m])) for x in sums.values()]
        print(f"    RMS over its {len(profiles[m])} points: answer {rms[0]:.1f}, "
              f"interpolated {rms[1]:.1f}, run {rms[2]:.1f} rpm")  # fmt: skip


def _overall(model, targets, what):
    d = [model[k] - t.rpm for k, t in targets.items() if k in model]
    print(f"{what}, over all {len(d)} points: RMS {math.sqrt(sum(x * x for x in d) / len(d)):.1f}"
          f" rpm, max {max(abs(x) for x in d):.1f} rpm")  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
