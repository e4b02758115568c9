"""Write the reconstructed campaign into RAW (default raw/): one lab-log session
folder per moisture content and run, made from the report's published tables in
labdata/ and a seed. The data are reconstructed, not measured; the folder's
README.md says so and gives the command that regenerates it.

The default seed is the one of the committed raw/ folder. An existing folder is
replaced only if it was itself written by 'sandcal synth' (or with --force).
"""

from __future__ import annotations

HELP = "write the reconstructed campaign (from labdata/) into raw/"


def add_arguments(p):
    from ..synth import BUNDLED_SEED

    p.add_argument("raw", nargs="?", default="raw", help="folder to write (default raw/)")
    p.add_argument("--labdata", default="labdata", help="published tables (default labdata/)")
    p.add_argument(
        "--seed",
        type=int,
        default=BUNDLED_SEED,
        help=f"random seed (default {BUNDLED_SEED}, the committed raw/)",
    )
    p.add_argument(
        "--processed", default="processed", help="output folder for --truth (default processed/)"
    )
    p.add_argument(
        "--truth",
        nargs="?",
        const="synth_truth.nc",
        default=None,
        metavar="FILE",
        help="also write the true lines as netCDF (default name synth_truth.nc, "
        "in --processed unless FILE has a folder)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace RAW even if it holds files not written by sandcal synth",
    )


def run(args) -> int:
    from pathlib import Path

    from .. import synth
    from ..io.atomic import write_netcdf_atomic
    from ..io.labdata import read_labdata
    from ..io.rawlogs import write_campaign

    tables = read_labdata(args.labdata)
    camp = synth.study_campaign(tables, seed=args.seed)
    cmd = f"sandcal synth {Path(args.raw).name} --seed {args.seed} --force"
    write_campaign(args.raw, camp.sessions, synth.readme_text(args.seed, cmd), force=args.force)
    print(
        f"wrote {len(camp.sessions)} reconstructed sessions ({camp.n_readings} readings) "
        f"to {args.raw}/ (seed {args.seed}; not measured data)"
    )
    if args.truth:
        t = Path(args.truth)
        dest = t if t.parent != Path(".") else Path(args.processed) / t
        write_netcdf_atomic(camp.truth, dest)
        print(f"wrote the true lines to {dest}")
    return 0
