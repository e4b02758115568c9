"""Self-consistency of the calibration: does it recover a known answer from
"experiments" made by sandcal's own DEM?

    python benchmarks/bench_self_consistency.py --preset fast --workers 2 --out selfcons.json
    python benchmarks/bench_self_consistency.py --preset smoke     # a quick end-to-end check

A campaign shaped like the study's (300 / 400 / 500 kPa; moistures 0 / 2 / 4 %
with the masses of ``sandcal.calibrate.targets.STUDY_SELECTION``) is simulated
at a known truth: the drive of the measured ``fast`` calibration
(``benchmarks/calibrations/fast_cal2a_model_vs_experiment.csv``), CEDs of
12,000 and 21,000 J/m^3 at 2 and 4 %, the dry bulk density of
``labdata/bulk_density.csv`` and moist ones ``--bulk-truth-factor`` (0.88) times
the table's, whose values are the centres of the calibration's prior (so the
data must move the bulk density 1.2 prior sd; ``--fixed-bulk`` fixes it at
the truth instead), on a bed seed other than the calibration's, with
lab-like noise (``sandcal.synth.dem_targets``). ``--sand-contact CSV`` (as
``sandcal calibrate`` takes) gives the campaign a contact law per moisture,
a known input that the calibration is given too. The same simulator is then
calibrated against it. Printed: per parameter the truth, the estimate, its
standard error and the z-score; the worst |z|; the CEDs' relative errors; the
DEM runs (campaign and calibration) and the wall times. ``--out`` writes the
same as JSON. Issue 9 asks for every |z| <= 3 and each CED's relative standard
error <= 25 %.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
DRIVE_CSV = ROOT / "benchmarks" / "calibrations" / "fast_cal2a_model_vs_experiment.csv"
BULK_CSV = ROOT / "labdata" / "bulk_density.csv"
POINTS = (300.0, 400.0, 500.0)


def study_truth(
    ceds: dict, drive_csv=DRIVE_CSV, bulk_csv=BULK_CSV, bulk_factor=1.0, sand: dict | None = None
):
    """The known answer: the drive per point of *drive_csv* (its no-sand rows),
    *ceds* (moisture [percent] -> J/m^3; 0 % is 0) and the bulk densities of
    *bulk_csv*, the moist ones times *bulk_factor*; *sand* the contact law per
    moisture (``io.labdata.read_sand_contact``), none by default."""
    from sandcal.io.labdata import read_bulk_density
    from sandcal.synth.dem_targets import CampaignTruth

    df = pd.read_csv(drive_csv, comment="#")
    drive = df[(df.moisture_percent == 0) & (df.mass_kg == 0) & df.point_kPa.isin(POINTS)]
    bulk = read_bulk_density(bulk_csv)
    moist = [0.0, *sorted(ceds)]
    return CampaignTruth(
        period=dict(zip(drive.point_kPa, drive.period_s, strict=True)),
        t_stall=dict(zip(drive.point_kPa, drive.t_stall_Nm, strict=True)),
        ced={0.0: 0.0, **ceds},
        bulk_density={m: bulk[m] * (bulk_factor if m > 0 else 1.0) for m in moist},
        sand=sand or {},
    )


def run(args) -> dict:
    """Build the campaign, calibrate it, and return the figures."""
    from sandcal.calibrate import STUDY_SELECTION, Settings, calibrate
    from sandcal.calibrate.settings import BED_SCATTER_RPM
    from sandcal.contact import lammps_simulator
    from sandcal.io.labdata import read_sand_contact
    from sandcal.synth.dem_targets import dem_targets, recovery

    ceds = dict(zip((2.0, 4.0), args.ced, strict=True))
    factor = 1.0 if args.fixed_bulk else args.bulk_truth_factor
    sand = read_sand_contact(args.sand_contact) if args.sand_contact else {}
    truth = study_truth(ceds, bulk_factor=factor, sand=sand)
    prior = study_truth(ceds).bulk_density  # the table
    work = Path(args.workdir or tempfile.mkdtemp(prefix="sandcal-selfcons-"))
    # the LAMMPS model, honouring a run's own contact law (as sandcal calibrate's)
    sim = lammps_simulator(preset=args.preset, workdir=work / "dem", mpi_ranks=1)
    masses = {m: list(STUDY_SELECTION[m]) for m in truth.moistures}
    t0 = time.perf_counter()
    targets = dem_targets(
        sim,
        truth,
        masses,
        bed_seeds=args.bed_seeds,
        runs=args.runs,
        rpm_se=args.rpm_se,
        baseline_spread=args.baseline_spread,
        noise_seed=args.noise_seed,
        workers=args.workers,
        cache=work / "campaign",  # a stopped benchmark goes on with the same --workdir
    )
    t1 = time.perf_counter()
    settings = Settings(
        bed_scatter_rpm=BED_SCATTER_RPM.get(args.preset, 0.0),
        bulk_density=truth.bulk_density if args.fixed_bulk else prior,
        calibrate_bulk=not args.fixed_bulk,
        max_runs=args.max_runs,
        verify_rounds=args.verify_rounds,
        verify_seeds=args.verify_seeds,
        sand_contact=sand,
        error_draws=args.error_draws,
        dem_errors=args.dem_errors,
        dem_polish=args.dem_polish,
    )
    ds = calibrate(
        targets, sim, masses=masses, cache=work / "runs", workers=args.workers, settings=settings
    )
    t2 = time.perf_counter()
    rec = recovery(ds, truth)
    rows = rec.to_dataframe().reset_index(drop=True)
    wet = rows[(rows.parameter == "ced") & (rows.coordinate > 0)]
    return {
        "preset": args.preset,
        "workers": args.workers,
        "bed_seeds": list(args.bed_seeds),
        "noise_seed": args.noise_seed,
        "sand_contact": {f"{m:g}": law for m, law in sand.items()},
        "parameters": rows.to_dict(orient="records"),
        "worst_abs_z": rec.attrs["worst_abs_z"],
        "ced_relative_error": {
            f"{r.coordinate:g}": (r.estimate - r.truth) / r.truth for r in wet.itertuples()
        },
        "ced_relative_se": {f"{r.coordinate:g}": r.relative_se for r in wet.itertuples()},
        "campaign_runs": targets.attrs["n_campaign_runs"],
        "calibration_runs": ds.attrs["n_simulations_new"],
        "calibration_runs_used": ds.attrs["n_simulations_used"],
        "campaign_wall_s": t1 - t0,
        "calibration_wall_s": t2 - t1,
        "rms_difference": ds.attrs["rms_difference"],
        "dem_noise_rpm": ds.attrs["dem_noise_rpm"],
        "chi2_reduced": ds.attrs["chi2_reduced"],
        "dem_polish": json.loads(ds.attrs.get("dem_polish", "{}")),
        "workdir": str(work),
    }


def report(out: dict) -> str:
    """The figures as text."""
    lines = [f"{'parameter':<13}{'at':>6}  {'truth':>11}  {'estimate':>11}  {'se':>10}  {'z':>6}"]
    for r in out["parameters"]:
        z = "fixed" if r["fixed"] else f"{r['z']:6.2f}"
        lines.append(
            f"{r['parameter']:<13}{r['coordinate']:6g}  {r['truth']:11.5g}  {r['estimate']:11.5g}  "
            f"{r['se']:10.3g}  {z:>6}  [{r['units']}]"
        )
    worst = out["worst_abs_z"]
    lines.append(
        f"worst |z|: {worst:.2f} (goal <= 3)" if math.isfinite(worst) else "worst |z|: undefined"
    )
    for m, e in out["ced_relative_error"].items():
        rse = out["ced_relative_se"][m]
        lines.append(f"CED {m} %: relative error {e:+.1%}, relative se {rse:.1%} (goal <= 25 %)")
    lines.append(
        f"DEM runs: {out['campaign_runs']} for the campaign, {out['calibration_runs']} new for "
        f"the calibration ({out['calibration_runs_used']} used); "
        f"wall {out['campaign_wall_s']:.0f} s + {out['calibration_wall_s']:.0f} s "
        f"({out['preset']}, {out['workers']} worker(s))"
    )
    lines.append(
        f"model - campaign RMS {out['rms_difference']:.1f} rpm, "
        f"DEM noise {out['dem_noise_rpm']:.1f} rpm"
    )
    for m, v in out.get("dem_polish", {}).items():
        lines.append(
            f"DEM polish {m} %: CED {v['from']:.0f} -> {v['to']:.0f} J/m^3, chi-square of its "
            f"runs {v['chi2_before']:.1f} -> {v['chi2_after']:.1f}, "
            f"{'kept' if v['kept'] else 'not kept'} ({v.get('rounds', 1)} round(s))"
        )
    return "\n".join(lines)


def _finite(obj):
    """*obj* with every NaN as None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and math.isnan(obj):
        return None
    return obj


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=("smoke", "fast", "r3mm"), default="fast")
    ap.add_argument("--workers", type=int, default=1, help="DEM runs side by side")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    ap.add_argument(
        "--ced", type=float, nargs=2, default=(12000.0, 21000.0), help="true CEDs at 2 and 4 %%"
    )
    ap.add_argument(
        "--bed-seeds", type=int, nargs="+", default=[7], help="the campaign's bed seeds"
    )
    ap.add_argument("--noise-seed", type=int, default=0, help="seed of the measurement noise")
    ap.add_argument("--rpm-se", type=float, default=6.0, help="rpm standard error per run [1/min]")
    ap.add_argument("--runs", type=int, default=2, help="runs (days) per moisture")
    ap.add_argument("--baseline-spread", type=float, default=25.0, help="[1/min]")
    ap.add_argument("--max-runs", type=int, default=80, help="cap on the calibration's DEM runs")
    ap.add_argument(
        "--bulk-truth-factor",
        type=float,
        default=0.88,
        help="true moist bulk density / the table's (the prior centre) [1]",
    )
    ap.add_argument(
        "--verify-rounds",
        type=int,
        default=2,
        help="verification rounds, as sandcal calibrate's option (default 2, its default; "
        "the checks recorded up to commit 27f2e64 ran with 0)",
    )
    ap.add_argument(
        "--verify-seeds", type=int, default=2, help="as sandcal calibrate's option (default 2)"
    )
    ap.add_argument(
        "--error-draws",
        type=int,
        default=40,
        help="as sandcal calibrate's option (default 40, its default; the checks recorded "
        "up to commit 5df6fb2 ran without it: bench_error_check.py replays them with it)",
    )
    ap.add_argument(
        "--fixed-bulk",
        action="store_true",
        help="do not calibrate the bulk density: the calibration gets the true one",
    )
    ap.add_argument(
        "--dem-errors",
        action="store_true",
        help="with --fixed-bulk: the CEDs' errors from the DEM's own slopes, as sandcal "
        "calibrate --dem-errors (36 runs more)",
    )
    ap.add_argument(
        "--dem-polish",
        action="store_true",
        help="as sandcal calibrate --dem-polish: each moist CED moved to where the DEM's own "
        "runs fit the campaign best (needs --verify-rounds 1 or more)",
    )
    ap.add_argument(
        "--sand-contact",
        type=Path,
        default=None,
        metavar="CSV",
        help="a contact law per moisture for the campaign and the calibration, as "
        "sandcal calibrate --sand-contact takes (default: the model's everywhere)",
    )
    ap.add_argument(
        "--workdir",
        default=None,
        help="DEM runs and run caches (default: a temp folder); the same folder again "
        "resumes a benchmark that was stopped",
    )
    args = ap.parse_args(argv)
    if args.dem_errors and not args.fixed_bulk:
        ap.error(
            "--dem-errors needs --fixed-bulk (as sandcal calibrate's needs a fixed bulk density)"
        )
    if args.dem_polish and args.verify_rounds < 1:
        ap.error("--dem-polish needs --verify-rounds 1 or more (as sandcal calibrate's)")
    out = run(args)
    print(report(out))
    if args.out:
        args.out.write_text(json.dumps(_finite(out), indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
