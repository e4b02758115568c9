"""Which data would identify the CED? A design check on a finished
self-consistency benchmark (``bench_self_consistency.py --workdir W``), no new
simulation.

    python benchmarks/bench_ced_design.py W [--beds 4] [--extra-masses 8.75 11.25]
    python benchmarks/bench_ced_design.py --processed P [--sand-contact CSV] [--verify-rounds 3]

Issue 9 asks for each moist CED with a relative standard error of at most
25 %, and, where the data cannot give that, for the data that would. This
check answers the second part with numbers. It replays the benchmark's
calibration from its caches (``bench_error_check.replay``; or, with
``--processed``, a finished `fast` calibration on the lab's campaign), takes the
calibration's own surrogate at its answer, and computes for each moisture the
Cramér-Rao bound on the CED's standard error: the inverse of the Fisher
information of the points at that moisture about (CED, bulk density),

    F = sum_i g_i g_i^T / sigma_i^2  (+ 1 / prior_sd^2 on the bulk density),
    g_i = d rpm_i / d(CED, bulk),  sigma_i^2 = se_i^2 + sigma_DEM^2 / beds,

with the drive held at the answer (the dry stage fixes it), for several
designs: the calibration's own; the bulk density measured (no bulk
parameter); more bed seeds a point; no DEM noise at all (the lab's own error
the only one); and extra masses between the campaign's (their lab error taken
as the mean of the moisture's other points at that pressure).

The gradients are the surrogate's, by central differences. A pair whose two
sides straddle a stall (one 0 rpm, one turning) gives no gradient (NaN): a
response that jumps carries no linear information, and must not decide the
fit. Such a point is left out whole from the two-parameter bounds (keeping its
other component would make it a measurement of one parameter alone), and from
the one-parameter ones where its CED step straddles. The
surrogate is steeper in bed height than the DEM (``docs/calibration.md``, "Are
the errors honest?"), so each figure is a lower bound of what the DEM would
give: a design that misses 25 % here misses it there too.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from sandcal.calibrate.settings import is_stalled

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_error_check as bec  # noqa: E402
import bench_surrogate as bsu  # noqa: E402


def gradient(S, theta, moisture, mass, point, h_ced, h_bulk):
    """d rpm / d(CED, bulk density) of surrogate *S* at *theta* [rpm m^3/J,
    rpm m^3/kg]; NaN for a component whose two sides straddle a stall."""
    ced, bulk = theta.ced[moisture], theta.bulk[moisture]
    period, t_stall = theta.period[point], theta.t_stall[point]

    def rpm(e, b):
        return S.rpm(moisture, mass, e, period, t_stall, point, b)

    out = []
    for (e1, b1), (e2, b2), h in (
        ((ced + h_ced, bulk), (max(ced - h_ced, 0.0), bulk), h_ced + min(h_ced, ced)),
        ((ced, bulk + h_bulk), (ced, bulk - h_bulk), 2 * h_bulk),
    ):
        r1, r2 = rpm(e1, b1), rpm(e2, b2)
        out.append(math.nan if is_stalled(r1) != is_stalled(r2) else (r1 - r2) / h)
    return np.array(out)


def ced_se(rows, sigma_dem, beds, prior_sd):
    """The Cramér-Rao bound on the CED's se from *rows* ``(gradient, lab se,
    beds run)``, each point's DEM noise that of a mean over *beds* beds (None:
    the beds the calibration ran; 0: no DEM noise); *prior_sd* None: the bulk
    density known (a one-parameter problem). A row with a NaN component (a
    step across a stall) is left out: whole in two parameters, by its CED
    component in one."""
    F = np.zeros((2, 2))
    for g, se, n in rows:
        if np.isnan(g[0]) or (prior_sd is not None and np.isnan(g[1])):
            continue
        k = n if beds is None else beds
        var = se**2 + (sigma_dem**2 / k if k else 0.0)
        F += np.outer(g, g) / var
    if prior_sd is None:
        return 1.0 / math.sqrt(F[0, 0]) if F[0, 0] > 0 else math.inf
    F[1, 1] += 1.0 / prior_sd**2
    try:
        cov = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        return math.inf
    return math.sqrt(cov[0, 0]) if cov[0, 0] > 0 else math.inf


def designs(st, theta, moisture, beds, extra_masses):
    """``{name: CED se bound}`` at *moisture* for each design."""
    targets = [t for t in st.problem.targets if t.moisture == moisture and t.mass > 0]
    ced, bulk = theta.ced[moisture], theta.bulk[moisture]
    h_ced, h_bulk = max(500.0, 0.05 * ced), 0.01 * bulk
    rows = []
    for t in targets:
        n = max(1, len(st.seed_runs((moisture, t.mass, t.point))[0]))
        rows.append((gradient(st.S, theta, moisture, t.mass, t.point, h_ced, h_bulk), t.se, n))
    extra = []
    for m in extra_masses:
        for p in st.problem.points:
            se = float(np.mean([t.se for t in targets if t.point == p]))
            extra.append((gradient(st.S, theta, moisture, m, p, h_ced, h_bulk), se, 1))
    sig = st.sigma
    prior = st.settings.bulk_prior_rel * st.settings.bulk_for(moisture)
    g = np.array([r[0] for r in rows])
    for j, (step, what, unit) in enumerate(
        ((1e4, "a CED step of", "J/m^3"), (100.0, "a bulk-density step of", "kg/m^3"))
    ):
        d = np.abs(g[:, j]) * step
        d = d[~np.isnan(d)]
        rms, top = (math.sqrt(np.mean(d**2)), d.max()) if d.size else (math.nan, math.nan)
        print(f"  {what} {step:g} {unit} moves its {d.size} points by RMS {rms:.1f} rpm, "
              f"at most {top:.1f} (the surrogate)")  # fmt: skip
    tag = "+" + "/".join(f"{m:g}" for m in extra_masses) + " kg"
    return {
        "as calibrated (its beds, bulk prior)": ced_se(rows, sig, None, prior),
        "1 bed a point": ced_se(rows, sig, 1, prior),
        "bulk density measured": ced_se(rows, sig, None, None),
        f"{beds} beds a point": ced_se(rows, sig, beds, prior),
        f"{beds} beds, bulk measured": ced_se(rows, sig, beds, None),
        "no DEM noise (lab error only)": ced_se(rows, sig, 0, prior),
        "no DEM noise, bulk measured": ced_se(rows, sig, 0, None),
        f"{tag} (1 bed)": ced_se(rows + extra, sig, 1, prior),
        f"{tag}, bulk measured": ced_se(rows + extra, sig, 1, None),
        f"{tag}, {beds} beds, bulk measured": ced_se(rows + extra, sig, beds, None),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "workdir", nargs="?", help="the --workdir of a finished bench_self_consistency.py"
    )
    ap.add_argument("--processed", type=Path, default=None,
                    help="instead: a processed folder whose fast calibration finished")  # fmt: skip
    ap.add_argument("--sand-contact", default=None, help="that calibration's --sand-contact")
    ap.add_argument("--beds", type=int, default=4, help="bed seeds a point in the designs")
    ap.add_argument("--extra-masses", type=float, nargs="*", default=[8.75, 11.25])
    bec.add_replay_arguments(ap)
    args = ap.parse_args(argv)
    if (args.workdir is None) == (args.processed is None):
        ap.error("give a self-consistency workdir or --processed, one of them")
    if args.processed is not None:
        st, truth = bsu.replay(args.processed, args.verify_rounds, args.sand_contact)[0], None
    else:
        st, truth = bec.replay(args)
    theta = st.theta
    from sandcal.calibrate.surrogate import CED_SCALE

    print(f"DEM noise {st.sigma:.1f} rpm; the surrogate at the calibration's answer")
    print(
        f"the surrogate's CED coefficient: the sand torque x (1 + {st.S.q[2]:.4g} CED / "
        f"{CED_SCALE:g} J/m^3), fitted to {st.S.n} runs (lower bound {st.S.G_MIN:g})"
    )
    for m in [m for m in st.problem.moistures if m > 0]:
        ref = truth.ced[m] if truth else theta.ced[m]
        known = (
            f" (truth {truth.ced[m]:.0f})" if truth else "",
            f" (truth {truth.bulk_density[m]:.0f})" if truth else "",
        )
        print(
            f"\n{m:g} %: CED {theta.ced[m]:.0f} J/m^3{known[0]}, "
            f"bulk density {theta.bulk[m]:.0f} kg/m^3{known[1]}"
        )
        rel = "rel. to truth" if truth else "rel. to est."
        table = designs(st, theta, m, args.beds, args.extra_masses)
        print(f"{'design':<40}{'CED se bound':>14}{rel:>15}")
        for name, se in table.items():
            if se > 100 * ref:  # no gradient: the points do not see the CED there
                print(f"{name:<40}{'none':>14}{'> 100 times':>15}")
            else:
                print(f"{name:<40}{se:>14.0f}{100 * se / ref:>14.0f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
