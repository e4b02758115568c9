"""Are the calibration's standard errors honest? A check on a finished
self-consistency benchmark (``bench_self_consistency.py --workdir W``), no new
simulation.

    python benchmarks/bench_error_check.py W --draws 40 --surrogate-rpm 0 20

It replays the benchmark's calibration from the run caches in ``W`` (the
campaign in ``W/campaign``, the calibration in ``W/runs``; ``--max-runs 0``),
then, at the answer, compares three standard errors of every parameter with
its known truth:

* ``linear``: the calibration's own (``uncertainty.parameter_errors``: every
  target's error propagated linearly through the solve on the surrogate);
* ``boot``: a parametric bootstrap, the targets and the no-sand baselines
  redrawn from their errors and the whole solve repeated (global, not local)
  on the same surrogate, so a kink or a second minimum of the surrogate's
  objective shows;
* ``boot+S``: the same with each point with sand also shifted by an error of
  the surrogate's own prediction, ``--surrogate-rpm`` (the prequential error
  of ``bench_surrogate.py``: 14-19 rpm for dry and 2 % runs, 42 for a new bed).

``boot+prequential`` takes that error from the replayed path itself, per moisture
(``uncertainty.prequential_error``, a robust scale of its misses): what
``sandcal calibrate --error-draws N`` does (``uncertainty.honest_errors``).

Printed: per parameter truth, estimate and each se with its z-score, and the
worst |z| of each. The check must be given the benchmark's arguments where they
were not its defaults (``--ced``, ``--bulk-truth-factor``, ``--verify-rounds``,
``--verify-seeds``, ``--max-runs`` are the only ones it reads).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_self_consistency as bsc  # noqa: E402


def replay(args):
    """The benchmark's calibration state and truth, from the caches in args.workdir."""
    from sandcal.calibrate import STUDY_SELECTION, Settings
    from sandcal.calibrate.calibration import search
    from sandcal.calibrate.settings import BED_SCATTER_RPM
    from sandcal.contact import lammps_simulator
    from sandcal.synth.dem_targets import dem_targets

    work = Path(args.workdir)
    ceds = dict(zip((2.0, 4.0), args.ced, strict=True))
    truth = bsc.study_truth(ceds, bulk_factor=args.bulk_truth_factor)
    prior = bsc.study_truth(ceds).bulk_density
    sim = lammps_simulator(preset="fast", workdir=work / "dem", mpi_ranks=1)
    masses = {m: list(STUDY_SELECTION[m]) for m in truth.moistures}
    targets = dem_targets(sim, truth, masses, cache=work / "campaign")  # the benchmark's defaults
    settings = Settings(
        bed_scatter_rpm=BED_SCATTER_RPM["fast"],
        bulk_density=prior,
        calibrate_bulk=True,
        max_runs=0,
        verify_rounds=args.verify_rounds,
        verify_seeds=args.verify_seeds,
    )
    st, _ = search(targets, sim, masses=masses, cache=work / "runs", settings=settings)
    return st, truth


def flat(theta) -> dict:
    """The parameters of *theta* by (name, coordinate), the fixed 0 % CED left out."""
    out = {("t_stall", p): v for p, v in theta.t_stall.items()}
    out |= {("period", p): v for p, v in theta.period.items()}
    out |= {("ced", m): v for m, v in theta.ced.items() if m > 0}
    out |= {("bulk", m): v for m, v in theta.bulk.items()}
    return out


def add_replay_arguments(ap) -> None:
    """The benchmark's arguments that :func:`replay` reads, with its defaults."""
    ap.add_argument("--ced", type=float, nargs=2, default=[12000.0, 21000.0])
    ap.add_argument("--bulk-truth-factor", type=float, default=0.88)
    ap.add_argument("--verify-rounds", type=int, default=2)
    ap.add_argument("--verify-seeds", type=int, default=2)


def replay_defaults(workdir) -> argparse.Namespace:
    """:func:`replay`'s arguments for *workdir* with the benchmark's defaults."""
    ap = argparse.ArgumentParser()
    ap.add_argument("workdir")
    add_replay_arguments(ap)
    return ap.parse_args([str(workdir)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workdir", help="the --workdir of a finished bench_self_consistency.py")
    ap.add_argument("--draws", type=int, default=40)
    ap.add_argument("--surrogate-rpm", type=float, nargs="+", default=[20.0])
    add_replay_arguments(ap)
    args = ap.parse_args(argv)
    from sandcal.calibrate.uncertainty import bootstrap_errors, parameter_errors, prequential_error

    st, truth = replay(args)
    true = flat(truth_theta(truth))
    est = flat(st.theta)
    _, lin, _ = parameter_errors(st)
    cols = {"linear": {k: lin[k] for k in est}}
    for s in sorted(set([0.0, *args.surrogate_rpm])):
        errs = bootstrap_errors(st, st.theta, args.draws, dict.fromkeys(st.problem.moistures, s))
        cols[f"boot+S{s:g}" if s else "boot"] = errs
    pre = prequential_error(st)
    print(
        "prequential surrogate error (robust, per moisture): "
        + ", ".join(f"{m:g} %: {v:.1f} rpm" for m, v in pre.items())
    )
    cols["boot+prequential"] = bootstrap_errors(st, st.theta, args.draws, pre)
    head = f"{'parameter':<12}{'truth':>10}{'estimate':>10}"
    print(head + "".join(f"{c:>22}" for c in cols))
    worst = {c: 0.0 for c in cols}
    for k, e in est.items():
        line = f"{k[0] + ' ' + format(k[1], 'g'):<12}{true[k]:>10.5g}{e:>10.5g}"
        for c, se in cols.items():
            z = (e - true[k]) / se[k] if se[k] > 0 else math.inf
            worst[c] = max(worst[c], abs(z))
            line += f"{se[k]:>14.4g} z {z:>5.2f}"
        print(line)
    print("worst |z|: " + ", ".join(f"{c} {w:.2f}" for c, w in worst.items()))
    return 0


def truth_theta(truth):
    """The campaign's truth as a :class:`~sandcal.calibrate.search.Theta`."""
    from sandcal.calibrate.search import Theta

    return Theta(
        t_stall=dict(truth.t_stall),
        period=dict(truth.period),
        ced=dict(truth.ced),
        bulk={m: b for m, b in truth.bulk_density.items() if m > 0},
    )


if __name__ == "__main__":
    raise SystemExit(main())
