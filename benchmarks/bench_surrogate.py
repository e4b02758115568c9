"""How well does the surrogate predict a DEM run it has not seen?

    python benchmarks/bench_surrogate.py PROCESSED [--floor 8.2] [--json out.json]

The search steers by the surrogate (``sandcal.calibrate.surrogate``): it
moves the parameters to where the surrogate, fitted to the runs so far,
predicts the best fit, and runs the DEM there. So the figure that matters is
the error of a prediction for a run that was not yet made. This benchmark
measures it *prequentially* (Dawid 1984) on a finished calibration's run
cache, with no new simulations:

1. It replays ``sandcal calibrate`` with the demo's arguments on
   ``PROCESSED/cache/runs`` (the `fast` noise floor set to ``--floor``) with
   no new run allowed (``--max-runs 0``), which gives every cached run on the
   calibration's path its targets (moisture, mass, point). A run the cache
   lacks is skipped; the replay goes on as far as the cache reaches.
2. The runs on that path are put in the order they were made (the cache's
   ``created`` time). For each batch made at the same time (finished within
   ``GAP_S`` of each other), the surrogate is fitted to the runs made before
   it and predicts the batch's rpm. The search asks for a whole round at
   once, so a run late in a round is predicted here from more runs than the
   search had: a little kinder to the surrogate than the search's view.
3. It prints the RMS, the median and the largest of prediction - run, over
   the runs with sand, per moisture, and apart for the runs whose bed (CED and
   bulk density at that moisture) no earlier run had: those are the moves the
   search makes.

``--variant`` picks a surrogate (``current``, or a candidate defined below),
so a change to the surrogate is measured on the same runs as today's.
"""

from __future__ import annotations

import argparse
import json
import pickle
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from sandcal.calibrate import settings as cal_settings
from sandcal.calibrate.calibration import search
from sandcal.calibrate.search import friction
from sandcal.calibrate.surrogate import CED_SCALE, LocalSurrogate, Surrogate
from sandcal.calibrate.uncertainty import prequential_rows
from sandcal.pipeline import _calibration_inputs

GAP_S = 5.0  # runs made within this many seconds of each other form one batch


def replay(processed: Path, verify_rounds: int = 3, sand_contact=None, beds=False):
    """A finished ``sandcal calibrate --preset fast`` on *processed* (the demo's
    arguments, *verify_rounds*, *sand_contact*), replayed from its run cache
    with no new run (nothing is written to the cache): its state and settings.
    *beds*: the simulator keeps *processed*'s settled beds (for a caller that
    goes on to run), instead of a temp folder's."""
    work = processed if beds else Path(tempfile.mkdtemp(prefix="bench_replay_"))
    try:
        if not beds:
            shutil.copy(processed / "trendlines.nc", work / "trendlines.nc")
        sim, _, targets, settings = _calibration_inputs(
            work,
            "dem",
            points=(300.0, 400.0, 500.0),
            moistures=None,
            preset="fast",
            max_runs=0,
            verify_rounds=verify_rounds,
            verify_seeds=2,
            sand_contact=sand_contact,
        )
        st, _ = search(
            targets,
            sim,
            points=(300.0, 400.0, 500.0),
            cache=processed / "cache" / "runs",
            settings=settings,
        )
    finally:
        if not beds:
            shutil.rmtree(work, ignore_errors=True)
    return st, settings


def created_times(runs: Path) -> dict:
    """Each cached run's ``created`` time, by key, from a run cache folder."""
    out = {}
    for f in runs.glob("*.json"):
        d = json.loads(f.read_text())
        out[d["key"]] = np.datetime64(d["created"].replace("+00:00", ""))
    return out


def selfcons_runs(workdir: Path):
    """As :func:`tagged_runs`, for a finished ``bench_self_consistency.py
    --workdir`` at its defaults (``bench_error_check.replay``)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_error_check as bec

    st, _ = bec.replay(bec.replay_defaults(workdir))
    created = created_times(Path(workdir) / "runs")
    recs = [r for r in st.records() if r.cached and r.key in created and r.tags]
    return recs, created, st.problem, st.settings


def tagged_runs(processed: Path, floor: float, verify_rounds: int = 3, sand_contact=None):
    """The cached runs on the replayed calibration's path, with their targets
    and creation times, and the calibration's problem."""
    cal_settings.BED_SCATTER_RPM["fast"] = floor
    st, settings = replay(processed, verify_rounds, sand_contact)
    created = created_times(processed / "cache" / "runs")
    recs = [r for r in st.records() if r.cached and r.key in created and r.tags]
    return recs, created, st.problem, settings


def batches(recs, created):
    """The runs in the order they were made, cut where more than GAP_S passed."""
    order = sorted(recs, key=lambda r: created[r.key])
    out, cur, last = [], [], None
    for r in order:
        t = created[r.key]
        if last is not None and (t - last) / np.timedelta64(1, "s") > GAP_S and cur:
            out.append(cur)
            cur = []
        cur.append(r)
        last = t
    if cur:
        out.append(cur)
    return out


def prequential(recs, created, problem, guess, make=Surrogate, min_train=10):
    """Rows ``(moisture, mass, point, run rpm, predicted rpm, new bed)`` for
    each run with sand predicted from the runs made before its batch
    (``uncertainty.prequential_rows`` on the cache's timeline)."""

    def fit(train):
        return make(train, friction(train, problem), guess)

    return prequential_rows(batches(recs, created), fit, min_train)


def summary(rows) -> dict:
    """RMS / median / max of prediction - run [1/min], overall and by group."""

    def stats(sel):
        d = np.array([pr - y for (_, _, _, y, pr, _) in sel])
        if d.size == 0:
            return {"n": 0}
        return {
            "n": int(d.size),
            "rms": float(np.sqrt(np.mean(d**2))),
            "median_abs": float(np.median(np.abs(d))),
            "max_abs": float(np.max(np.abs(d))),
        }

    out = {"all": stats(rows)}
    for mo in sorted({r[0] for r in rows}):
        out[f"{mo:g} %"] = stats([r for r in rows if r[0] == mo])
    out["new bed"] = stats([r for r in rows if r[5]])
    out["seen bed"] = stats([r for r in rows if not r[5]])
    return out


LocalAnchors = LocalSurrogate  # the nearness-weighted anchors, now sandcal's --surrogate local


class CedAnchors(Surrogate):
    """The surrogate with each (moisture, mass) anchor also linear in the CED:
    the log-ratio of measured to fitted torque ``a + b (w - wm) + c (E - Em)
    / CED_SCALE``, *c* by least squares on the anchor's runs with a ridge of
    *ridge* (shrunk towards no CED term), so the CED's effect may differ in
    sign and size from mass to mass (``dem_slopes.md``: it speeds a barely
    covered paddle and slows a buried one)."""

    ridge = 1.0

    def _corr(self, group, mass, ced=0.0, bulk=0.0):
        key = (group, mass) if (group, mass) in self.anchors else (0.0, mass)
        if key not in self.anchors:
            return (0.0, 0.0, 0.0, 0.0, 0.0)
        memo = self.__dict__.setdefault("_memo", {})
        if key not in memo:
            v = np.asarray(self.anchors[key], float)
            w_, r_, x_ = v[:, 0], v[:, 1], v[:, 2] / CED_SCALE
            X = np.column_stack([np.ones_like(w_), w_ - w_.mean(), x_ - x_.mean()])
            P = np.diag([0.0, 1.0, self.ridge])  # ridges as _anchor_line's (1 in the slope)
            coef = np.linalg.solve(X.T @ X + P, X.T @ r_) if w_.size > 1 else [r_[0], 0, 0]
            memo[key] = (coef, float(w_.mean()), float(x_.mean()), float(w_.min()), float(w_.max()))
        coef, wm, xm, lo, hi = memo[key]
        return (float(coef[0] + coef[2] * (ced / CED_SCALE - xm)), float(coef[1]), wm, lo, hi)


def _local(**kw):
    return type("Local", (LocalAnchors,), kw)


class FreeG(Surrogate):
    """The surrogate with a CED coefficient that may be negative (the torque
    may fall with the CED, as a cohesive bed that holds its channel does)."""

    G_MIN = -1.0 / 11.0  # the torque stays positive up to CED 110,000 J/m^3


VARIANTS = {
    "ced-anchor": CedAnchors,
    "ced-anchor-ridge4": type("CedAnchors4", (CedAnchors,), {"ridge": 4.0}),
    "g-free": FreeG,
    "current": Surrogate,
    "local": _local(),
    "local-wide": _local(ced_scale=1.0, bulk_scale=0.2),
    "local-narrow": _local(ced_scale=0.25, bulk_scale=0.05),
    "local-noprior": _local(prior=0.0),
    "local-prior2": _local(prior=2.0),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("processed", type=Path)
    ap.add_argument("--floor", type=float, default=cal_settings.BED_SCATTER_RPM["fast"])
    ap.add_argument("--variant", default="current", choices=[*sorted(VARIANTS), "all"])
    ap.add_argument("--json", default=None)
    ap.add_argument("--verify-rounds", type=int, default=3, help="the calibration's")
    ap.add_argument("--sand-contact", default=None, help="the calibration's --sand-contact")
    ap.add_argument("--pickle", default=None, help="reuse the replay's runs from this file")
    ap.add_argument(
        "--selfcons",
        action="store_true",
        help="PROCESSED is a finished bench_self_consistency.py --workdir (its defaults)",
    )
    args = ap.parse_args(argv)
    if args.pickle and Path(args.pickle).exists():
        recs, created, problem, settings = pickle.loads(Path(args.pickle).read_bytes())
    else:
        recs, created, problem, settings = (
            selfcons_runs(args.processed)
            if args.selfcons
            else tagged_runs(args.processed, args.floor, args.verify_rounds, args.sand_contact)
        )
        if args.pickle:
            Path(args.pickle).write_bytes(pickle.dumps((recs, created, problem, settings)))
    print(f"{len(recs)} cached runs on the replayed path, {len(batches(recs, created))} batches")
    res = {}
    for name in [args.variant] if args.variant != "all" else sorted(VARIANTS):
        rows = prequential(recs, created, problem, settings.t_stall_guess, VARIANTS[name])
        res[name] = summary(rows)
        for group, s in res[name].items():
            if s["n"]:
                print(
                    f"{name:>10} {group:>9}: n {s['n']:3d}  RMS {s['rms']:6.1f}  "
                    f"median {s['median_abs']:5.1f}  max {s['max_abs']:6.1f} rpm"
                )
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
