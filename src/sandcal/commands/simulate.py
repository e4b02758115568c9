"""Run the LAMMPS model once at chosen conditions, to look at. The drive (period,
stall torque at --pressure) and the CED (at --moisture) come from
DIR/calibration.nc: at a calibrated point its own values, between points the
calibration's best fitted mapping (lowest AIC), else the nearest calibrated
point. --ced, --period and --t-stall set them by hand (all three: no
calibration needed). The bed's bulk density is that of the moisture content in
labdata/bulk_density.csv. Prints the steady rpm with its standard error and the
torques; writes to OUT the time series (series.nc), particle dumps that OVITO
and ParaView open (dump/*.lammpstrj), a snapshot picture of the bed and the
paddle at the end of the run (snapshot.jpg), the deck and the LAMMPS log."""

from __future__ import annotations

from . import options

HELP = "one LAMMPS run at chosen moisture, mass and pressure (rpm, series.nc, dump, picture)"


def add_arguments(p):
    p.add_argument(
        "--moisture", type=float, required=True, metavar="PCT", help="moisture content [%%]"
    )
    p.add_argument("--mass", type=float, required=True, metavar="KG", help="added sand [kg]")
    p.add_argument(
        "--pressure",
        type=float,
        default=None,
        metavar="KPA",
        help="air pressure [kPa] whose drive is taken from the calibration "
        "(not needed with --period and --t-stall)",
    )
    options.add_preset(p)
    options.add_model_config(p)
    p.add_argument(
        "--processed",
        default="processed",
        metavar="DIR",
        help="folder of calibration.nc; the run and its bed are kept in DIR/cache/dem "
        "(default processed/)",
    )
    p.add_argument(
        "--out",
        default=None,
        metavar="OUT",
        help="folder of the outputs (default DIR/simulate/<moisture>pct_<mass>kg_<pressure>kPa)",
    )
    p.add_argument("--ced", type=float, default=None, metavar="J_M3", help="CED [J/m^3] by hand")
    p.add_argument("--period", type=float, default=None, metavar="S", help="drive period [s]")
    p.add_argument(
        "--t-stall", type=float, default=None, metavar="NM", help="motor stall torque [N m]"
    )
    p.add_argument("--seed", type=int, default=1, help="bed seed (default 1, as calibrate)")
    p.add_argument(
        "--bulk-density",
        default=None,
        metavar="CSV",
        help="bulk density per moisture content (default labdata/bulk_density.csv)",
    )
    p.add_argument(
        "--dump-every",
        type=int,
        default=None,
        metavar="STEPS",
        help="particle dump every this many steps (default: about every 0.05 s "
        "of simulated time; 0: none)",
    )
    p.add_argument(
        "--image-every",
        type=int,
        default=0,
        metavar="STEPS",
        help="also a picture every this many steps in OUT/image/ (default 0: only the "
        "final snapshot)",
    )
    p.add_argument("--mpi-ranks", type=int, default=1, metavar="M", help="MPI ranks (default 1)")


def run(args) -> int:
    from .. import pipeline
    from ..errors import InputError

    if args.mpi_ranks < 1:
        raise InputError("--mpi-ranks must be at least 1", value=args.mpi_ranks)
    for flag, v in (("--dump-every", args.dump_every), ("--image-every", args.image_every)):
        if v is not None and v < 0:
            raise InputError(f"{flag} must be >= 0", value=v)
    done = pipeline.simulate(
        args.processed,
        moisture=args.moisture,
        mass=args.mass,
        pressure=args.pressure,
        ced=args.ced,
        period=args.period,
        t_stall=args.t_stall,
        out=args.out,
        preset=args.preset,
        seed=args.seed,
        bulk_density=args.bulk_density,
        dump_every=args.dump_every,
        image_every=args.image_every,
        mpi_ranks=args.mpi_ranks,
        model_config_file=args.model_config,
    )
    show(done, args.preset)
    return 0 if done.result.ok else 1


def show(done, preset: str = "") -> None:
    """What a person sees after ``sandcal simulate``."""
    c, r = done.conditions, done.result
    print(
        f"moisture {c.moisture:g} %, mass {c.mass:g} kg"
        + (f", pressure {c.pressure:g} kPa" if c.pressure is not None else "")
        + (f", preset {preset}" if preset else "")
    )
    print(f"  period       {c.period:.5g} s ({c.sources['period']})")
    print(f"  T_stall      {c.t_stall:.5g} N m ({c.sources['t_stall']})")
    print(f"  CED          {c.ced:.5g} J/m^3 ({c.sources['ced']})")
    print(f"  bulk density {c.bulk_density:.5g} kg/m^3 ({c.sources['bulk_density']})")
    if c.sand:
        print(f"  sand contact {c.sources['sand']}")
    print(f"run folder: {done.files.get('run_folder')}")
    if not r.ok:
        print(f"the run failed: {r.reason}")
        if r.log_tail:
            print("last lines of the LAMMPS output:\n" + r.log_tail[-2000:])
        return
    steady = "steady" if r.steady else f"NOT steady by t = {r.extra.get('t_end', 0):.2f} s"
    print(f"rpm {r.rpm:.1f} ± {r.rpm_se:.1f} ({steady})")
    print(
        f"torques [N m]: sand {r.sand_torque:.4g} ± {r.sand_torque_se:.2g}, "
        f"motor {r.motor_torque:.4g}, friction {r.friction_torque:.4g}"
    )
    for key, what in (
        ("series", "time series"),
        ("dump", "particle dumps (OVITO, ParaView)"),
        ("snapshot", "snapshot picture"),
        ("image", "pictures"),
    ):
        if key in done.files:
            print(f"wrote {done.files[key]}  ({what})")
