"""Every run of a run cache as one CSV row, in the order they finished: the
record of a calibration's DEM runs that ``benchmarks/calibrations/*_runs_*.csv``
hold (a run cache itself is kept as a tarball of its ``runs/`` folder).

    python benchmarks/cache_runs.py processed/cache --comment "step 19b: ..." --out runs.csv

Columns: ``finished_utc`` (the entry's ``created``), ``key`` (the first 16
hex digits of the cache key), the run's inputs (``SimParams``; ``sand`` as
``name=value`` pairs joined by ``;``, empty for the model's contact law),
``status``, ``rpm``, ``rpm_se``, ``sand_torque_Nm``, ``steady`` and ``wall_s``.
An entry that is not a run-cache JSON file is an error naming the file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

#: SimParams field -> column
COLUMNS = {
    "mass": "mass_kg",
    "ced": "ced_J_m3",
    "bulk_density": "bulk_density_kg_m3",
    "period": "period_s",
    "t_stall": "t_stall_Nm",
    "seed": "seed",
    "dt_scale": "dt_scale",
}
#: result field -> column
RESULTS = {
    "status": "status",
    "rpm": "rpm",
    "rpm_se": "rpm_se",
    "sand_torque": "sand_torque_Nm",
    "steady": "steady",
    "wall_s": "wall_s",
}
HEADER = ["finished_utc", "key", *COLUMNS.values(), "sand", *RESULTS.values()]


def rows(cache: Path) -> pd.DataFrame:
    """One row per entry of ``cache/runs/*.json``, sorted by when it was written."""
    out = []
    for f in sorted((Path(cache) / "runs").glob("*.json")):
        try:
            e = json.loads(f.read_text())
            p, r = e["params"], e["result"]
            row = {"finished_utc": e["created"], "key": e["key"][:16]}
            row |= {col: p.get(name) for name, col in COLUMNS.items()}
            row["sand"] = ";".join(f"{k}={v:g}" for k, v in p.get("sand", ()))
            if "status" not in r:  # every entry's result has one
                raise KeyError("status")
            row |= {col: r.get(name) for name, col in RESULTS.items()}
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{f}: not a run-cache entry ({exc})") from None
        out.append(row)
    df = pd.DataFrame(out, columns=HEADER)
    return df.sort_values(["finished_utc", "key"], kind="stable").reset_index(drop=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cache", type=Path, help="a run cache folder (holding runs/)")
    ap.add_argument("--out", type=Path, default=None, help="the CSV (default: stdout)")
    ap.add_argument("--comment", default="", help="a first '# ' line saying what the runs are")
    args = ap.parse_args(argv)
    try:
        df = rows(args.cache)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = (f"# {args.comment}\n" if args.comment else "") + df.to_csv(index=False)
    if args.out:
        tmp = args.out.with_name(args.out.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(args.out)
    else:
        sys.stdout.write(text)
    print(f"{len(df)} runs, {df.wall_s.sum() / 60:.1f} min of run wall", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
