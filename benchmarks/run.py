r"""Run every sandcal benchmark and print one table: figure | measured | goal.

    .venv/bin/python benchmarks/run.py            # everything (the calibration takes a while)
    .venv/bin/python benchmarks/run.py --quick    # shortened runs, for a quick look
    .venv/bin/python benchmarks/run.py --only fit # one benchmark (ingest, fit, dem, calibrate)
    .venv/bin/python benchmarks/run.py --no-lammps-calibration \
        --calibration processed/calibration.nc    # LAMMPS calibration's runs and wall time
                                                  # from a finished `sandcal calibrate`

Each benchmark is its own script in this folder (``bench_<name>.py``), run in a
subprocess exactly as a user would run it; this script reads the figures from
what it prints. The table, the machine (CPU count and model, Python and LAMMPS
versions), the date and every script's own output are written to
``benchmarks/RESULTS.md`` (``--output`` to change).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: RESULTS.json key of the machine the results were measured on
MACHINE_KEY = "_machine"

_NUM = r"([-+]?\d[\d,_]*(?:\.\d+)?(?:[eE][-+]?\d+)?)\s*([kKMG]?)"
_SCALE = {"": 1.0, "k": 1e3, "K": 1e3, "M": 1e6, "G": 1e9}


def parse_number(text: str, suffix: str = "") -> float:
    """``"1,234.5"`` -> 1234.5; a ``k``/``M``/``G`` suffix multiplies."""
    return float(text.replace(",", "").replace("_", "")) * _SCALE[suffix]


@dataclass
class Figure:
    """One figure in the table: where to find it in a script's output, and its goal."""

    name: str
    patterns: list[str]  # regexes; group 1 number, group 2 optional k/M/G suffix
    unit: str
    goal: str = ""
    ok: object = None  # callable(value) -> bool, or None where there is no goal
    fmt: str = "{:,.3g}"
    last: bool = False  # take the last match instead of the first
    scale: float = 1.0  # multiplies the number found (e.g. s -> min)
    full_only: bool = False  # measured only without --quick
    attr: str | None = None  # where to find it in a calibration.nc given by --calibration

    def find(self, output: str) -> float | None:
        for pat in self.patterns:
            hits = list(re.finditer(pat, output, re.IGNORECASE | re.MULTILINE))
            if hits:
                m = hits[-1] if self.last else hits[0]
                suffix = (m.group(2) or "") if m.lastindex >= 2 else ""
                return parse_number(m.group(1), suffix) * self.scale
        return None


@dataclass
class Bench:
    name: str
    script: str
    figures: list[Figure]
    quick_args: list[str] = field(default_factory=lambda: ["--quick"])
    timeout_s: float = 3600
    full_args: list[str] = field(default_factory=list)
    # full run only: make processed/trendlines.nc from the bundled raw/ in a scratch
    # folder and run the script there (the LAMMPS calibration reads it from cwd)
    needs_trendlines: bool = False


def _ge(goal):
    return lambda v: v >= goal


def _le(goal):
    return lambda v: v <= goal


BENCHES = [
    Bench(
        "ingest",
        "bench_ingest.py",
        [
            Figure(
                "ingest",
                [rf"{_NUM}\s*readings\s*/\s*s", rf"readings\s*/\s*s\s*[:=]?\s*{_NUM}"],
                "readings/s",
                "≥ 1 M readings/s",
                _ge(1e6),
                fmt="{:,.0f}",
            ),
            Figure(
                "ingest, best warm run",
                [rf"best warm run:\s*{_NUM}"],
                "readings/s",
                fmt="{:,.0f}",
            ),
            Figure(
                "ingest, CPU time per reading (all threads)",
                [rf"CPU time per reading:\s*{_NUM}\s*us"],
                "µs",
                fmt="{:.2f}",
            ),
            Figure(
                "ingest, peak memory (tracemalloc)",
                [rf"peak memory[^\n]*?:\s*{_NUM}\s*MB", rf"peak[^\n]*?{_NUM}\s*MB"],
                "MB",
                fmt="{:,.0f}",
            ),
            Figure(
                "ingest, size of the dense arrays",
                [rf"dense arrays[^\n]*:\s*{_NUM}\s*MB"],
                "MB",
                fmt="{:,.0f}",
            ),
        ],
    ),
    Bench(
        "fit",
        "bench_fit.py",
        [
            Figure(
                "fit, OLS",
                [
                    rf"OLS[^\n]*?{_NUM}\s*lines\s*/\s*s",
                    rf"{_NUM}\s*lines\s*/\s*s[^\n]*OLS",
                ],
                "lines/s",
                "≥ 100k lines/s",
                _ge(1e5),
                fmt="{:,.0f}",
            ),
            Figure(
                "fit, errors-in-variables (York)",
                [
                    rf"(?:ODR|York|EIV)[^\n]*?{_NUM}\s*lines\s*/\s*s",
                    rf"{_NUM}\s*lines\s*/\s*s[^\n]*(?:ODR|York|EIV)",
                ],
                "lines/s",
                fmt="{:,.0f}",
            ),
            Figure(
                "fit, whole `fit_trendlines` (regimes, both estimators, baselines)",
                [rf"whole fit_trendlines[^\n]*:\s*{_NUM}\s*lines\s*/\s*s"],
                "lines/s",
                fmt="{:,.0f}",
            ),
        ],
    ),
    Bench(
        "dem",
        "bench_dem.py",
        [
            Figure(
                "overhead vs bare `lmp`",
                [rf"overhead ratio[^\n]*?:\s*{_NUM}", rf"overhead[^\n]*?{_NUM}\s*(?:x|×)"],
                "×",
                "≤ 1.05×",
                _le(1.05),
                fmt="{:.3f}",
            ),
            Figure(
                "atom-steps/s, 1 MPI rank",
                [rf"^1 rank:\s*{_NUM}\s*atom-steps", rf"1 rank[^\n]*?{_NUM}\s*atom-steps"],
                "atom-steps/s",
                fmt="{:,.0f}",
            ),
            Figure(
                "atom-steps/s, 2 MPI ranks",
                [rf"^2 ranks:\s*{_NUM}\s*atom-steps", rf"2 ranks[^\n]*?{_NUM}\s*atom-steps"],
                "atom-steps/s",
                fmt="{:,.0f}",
            ),
            Figure(
                "`fast` preset, 10 kg: wall time per simulated second",
                [rf"preset fast:\s*{_NUM}\s*s wall"],
                "s",
                fmt="{:,.1f}",
            ),
            Figure(
                "`smoke` preset, 10 kg: wall time per simulated second",
                [rf"preset smoke:\s*{_NUM}\s*s wall"],
                "s",
                fmt="{:,.1f}",
            ),
            Figure(
                "`report` preset, 10 kg: wall time per simulated second (extrapolated)",
                [rf"preset report:\s*{_NUM}\s*s wall"],
                "s",
                fmt="{:,.0f}",
            ),
        ],
    ),
    Bench(
        "calibrate",
        "bench_calibrate.py",
        [
            Figure(
                "DEM runs per calibration (stand-in, worst of the seeds)",
                [r"stand-in: runs \d+\s*-\s*(\d+)", r"stand-in: runs (\d+)"],
                "runs",
                "≤ 40",
                _le(40),
                fmt="{:.0f}",
            ),
            Figure(
                "DEM runs per calibration (LAMMPS, `fast` preset)",
                [r"DEM runs: \d+ new, \d+ from the cache, (\d+) used"],
                "runs",
                "≤ 40",
                _le(40),
                fmt="{:.0f}",
                last=True,
                full_only=True,
                attr="n_simulations_used",
            ),
            Figure(
                "fast calibration, wall time",
                [r"LAMMPS fast: exit 0, wall (\d+(?:\.\d+)?) s"],
                "min",
                "≤ 30 min on 2 cores",
                _le(30),
                fmt="{:.1f}",
                scale=1 / 60,
                full_only=True,
                attr="calibration_wall_s",
            ),
        ],
        # without --quick the LAMMPS calibration on the bundled data runs too
        full_args=["--preset", "fast"],
        needs_trendlines=True,
        quick_args=["--seeds", "3"],
        timeout_s=2 * 3600,
    ),
    Bench(
        "stages",
        "bench_stages.py",
        [
            Figure(
                "the lab's protocol as one run: 3-stage run vs 3 cold runs, speed-up",
                [rf"speed-up of the staged run:\s*{_NUM}\s*x"],
                "×",
                fmt="{:.2f}",
            ),
            Figure(
                "3-stage run (300/400/500 kPa drives, 0 %, 10 kg), wall time",
                [rf"one 3-stage run:\s*{_NUM}\s*s wall"],
                "s",
                fmt="{:,.1f}",
            ),
        ],
        quick_args=["--preset", "smoke"],
        timeout_s=3600,
    ),
]


@dataclass
class Outcome:
    bench: Bench
    status: str  # ok, failed, missing, timeout
    output: str = ""
    wall_s: float = 0.0
    values: dict = field(default_factory=dict)
    quick: bool = False
    sources: dict = field(default_factory=dict)  # figure -> where it came from, if not the run
    when: str = ""  # UTC time the benchmark finished
    command: str = ""  # how the script was run


def run_bench(bench: Bench, *, quick: bool, python: str = sys.executable) -> Outcome:
    """Run one benchmark script and read its figures from its output."""
    script = HERE / bench.script
    if not script.is_file():
        return Outcome(bench, "missing", f"{script.name} does not exist yet")
    cmd = [python, str(script), *(bench.quick_args if quick else bench.full_args)]
    env = dict(os.environ, SANDCAL_NO_PROGRESS="1", MPLBACKEND="Agg")
    cwd = HERE.parent
    if bench.needs_trendlines and not quick:
        cwd = Path(tempfile.mkdtemp(prefix=f"sandcal-bench-{bench.name}-"))
        for step in (["ingest", str(HERE.parent / "raw")], ["fit", "--no-figures"]):
            subprocess.run(
                [python, "-m", "sandcal", *step, "--processed", str(cwd / "processed")],
                capture_output=True,
                text=True,
                env=env,
                cwd=cwd,
                check=True,
            )
    t0 = time.perf_counter()
    try:
        res = subprocess.run(
            cmd, capture_output=True, text=True, timeout=bench.timeout_s, env=env, cwd=cwd
        )
    except subprocess.TimeoutExpired as exc:
        out = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else exc.stdout or ""
        return Outcome(bench, "timeout", out, time.perf_counter() - t0)
    if quick and res.returncode == 2 and "unrecognized arguments" in res.stderr:
        # the script has no shortened mode: run it as it is
        return run_bench(replace(bench, quick_args=[], full_args=[]), quick=True)
    wall = time.perf_counter() - t0
    command = " ".join(["python", f"benchmarks/{bench.script}", *cmd[2:]])
    output = res.stdout + ("\n" + res.stderr if res.stderr.strip() else "")
    status = "ok" if res.returncode == 0 else f"failed (exit {res.returncode})"
    values = {f.name: f.find(res.stdout) for f in bench.figures}
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M")
    return Outcome(bench, status, output, wall, values, quick, when=when, command=command)


def fill_from_calibration(o: Outcome, path: Path) -> None:
    """Take the figures the run did not measure from a finished calibration.nc."""

    import xarray as xr

    with xr.open_dataset(path) as ds:
        attrs = dict(ds.attrs)
    ident = json.loads(attrs.get("simulator_identity", "{}"))
    if ident.get("simulator") != "sandcal.dem":
        print(f"  {path}: not a LAMMPS calibration ({ident.get('simulator')}); not used")
        return
    when = attrs.get("created") or dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC)
    for f in o.bench.figures:
        if f.attr and o.values.get(f.name) is None and f.attr in attrs:
            scale = f.scale if f.attr.endswith("_s") else 1.0
            o.values[f.name] = float(attrs[f.attr]) * scale
            o.sources[f.name] = (
                f"from {path.name} of {str(when)[:16]}, preset {ident.get('preset')}"
            )


def machine() -> dict[str, str]:
    """CPU count and model, OS, Python and LAMMPS versions."""
    from importlib.metadata import PackageNotFoundError, version

    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        lammps = version("lammps")
    except PackageNotFoundError:
        lammps = "not installed"
    try:
        from sandcal.dem import engine

        lammps += f" ({engine.lammps_version()})"
    except Exception:  # noqa: BLE001 - the table still gets written
        pass
    try:
        sandcal = version("sandcal")
    except PackageNotFoundError:
        sandcal = "not installed"
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    return {
        "CPU": model,
        "CPU count": f"{os.cpu_count()} (usable by this process: {usable})",
        "OS": f"{platform.system()} {platform.release()}",
        "Python": platform.python_version(),
        "LAMMPS (PyPI wheel, executable's version line)": lammps,
        "sandcal": sandcal,
    }


def rows(outcomes: list[Outcome]) -> list[tuple[str, str, str, str]]:
    """(figure, measured, goal, met) for every figure of every benchmark run."""
    out = []
    for o in outcomes:
        for f in o.bench.figures:
            v = o.values.get(f.name)
            if v is None:
                if o.status == "missing":
                    measured = "not run (no script)"
                elif f.full_only and o.quick:
                    measured = "not run here (--quick or --no-lammps-calibration)"
                else:
                    measured = f"not found in the output ({o.status})"
                met = ""
            else:
                measured = f"{f.fmt.format(v)} {f.unit}"
                if f.name in o.sources:
                    measured += f" ({o.sources[f.name]})"
                met = "" if f.ok is None else ("yes" if f.ok(v) else "**no**")
            out.append((f.name, measured, f.goal or "–", met))
    return out


def table(rows_: list[tuple[str, ...]], header=("figure", "measured", "goal", "met")) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows_]
    return "\n".join(lines)


DEFAULT_NOTE = (
    "The cores of this machine are shared with other work (other people's tests and "
    "LAMMPS runs), so every timing here is noisy and likely pessimistic; each script "
    "takes the best or the median of a few repeats where it can."
)


def results_md(outcomes: list[Outcome], *, note: str = DEFAULT_NOTE, mach=None) -> str:
    """RESULTS.md: the table, the machine (*mach*, default this one), and each
    benchmark's own output."""
    mach = mach or machine()
    whens = sorted(o.when for o in outcomes if o.when)
    if not whens:
        span = "(no time recorded)"
    else:
        span = whens[0] + (f" to {whens[-1]}" if whens[-1] != whens[0] else "")
    parts = [
        "# sandcal benchmark results",
        "",
        f"Measured {span} UTC with `python benchmarks/run.py` (the exact command of each "
        "benchmark is under its output below). Each figure sits beside its goal.",
        "",
        table(rows(outcomes)),
        "",
        "## Machine",
        "",
        *[f"- {k}: {v}" for k, v in mach.items()],
        "",
    ]
    if note:
        parts += [note, ""]
    parts += ["## Output of each benchmark", ""]
    for o in outcomes:
        parts += [
            f"### {o.bench.name}: {o.status}, {o.wall_s:.0f} s, {o.when} UTC",
            "",
            f"`{o.command or 'benchmarks/' + o.bench.script}`"
            + (f"; {', '.join(f'{k}: {v}' for k, v in o.sources.items())}" if o.sources else ""),
            "",
            "```",
            o.output.strip()[-6000:] or "(no output)",
            "```",
            "",
        ]
    return "\n".join(parts)


def save_outcomes(outcomes: list[Outcome], path: Path, mach=None) -> None:
    """RESULTS.json: every outcome, and under ``_machine`` the machine they
    were measured on (*mach*, default this one)."""
    data = {
        o.bench.name: {
            "status": o.status,
            "output": o.output,
            "wall_s": o.wall_s,
            "values": o.values,
            "quick": o.quick,
            "sources": o.sources,
            "when": o.when,
            "command": o.command,
        }
        for o in outcomes
    }
    data[MACHINE_KEY] = mach or machine()
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def load_machine(store: Path, md: Path | None = None) -> dict | None:
    """The machine the stored results were measured on: RESULTS.json's
    ``_machine``, else (a store written before it kept one) the "Machine"
    list of the RESULTS.md *md* written with them, else None."""
    if store.is_file():
        got = json.loads(store.read_text()).get(MACHINE_KEY)
        if got:
            return dict(got)
    if md is None or not md.is_file():
        return None
    lines = md.read_text().split("## Machine", 1)[-1].split("\n## ", 1)[0].splitlines()
    items = [ln[2:].split(": ", 1) for ln in lines if ln.startswith("- ") and ": " in ln]
    return {k: v for k, v in items} or None


def load_outcomes(path: Path) -> dict[str, Outcome]:
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    by_name = {b.name: b for b in BENCHES}
    return {name: Outcome(by_name[name], **rec) for name, rec in data.items() if name in by_name}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shortened runs (passes --quick on)")
    ap.add_argument(
        "--only",
        action="append",
        choices=[b.name for b in BENCHES],
        metavar="NAME",
        help="run only this benchmark (repeatable): " + ", ".join(b.name for b in BENCHES),
    )
    ap.add_argument(
        "--output",
        default=None,
        help="where to write the table (default benchmarks/RESULTS.md; with --only, "
        "nothing is written unless this is given)",
    )
    ap.add_argument("--no-write", action="store_true", help="print the table only")
    ap.add_argument(
        "--no-lammps-calibration",
        action="store_true",
        help="run the calibration benchmark with the stand-in only (the LAMMPS calibration "
        "on the bundled data takes about half an hour); see --calibration",
    )
    ap.add_argument(
        "--calibration",
        default=None,
        metavar="FILE",
        help="a calibration.nc made by `sandcal calibrate --preset fast`: the LAMMPS "
        "calibration's runs and wall time are read from it where the benchmark did not "
        "run that calibration (e.g. with --quick)",
    )
    ap.add_argument("--note", default="", help="a paragraph added under the machine")
    ap.add_argument(
        "--update",
        action="store_true",
        help="keep the earlier results (RESULTS.json) of the benchmarks not run now, and "
        "write the table of all of them",
    )
    ap.add_argument(
        "--rewrite",
        action="store_true",
        help="run nothing: write RESULTS.md again from RESULTS.json (e.g. with a new --note)",
    )
    args = ap.parse_args(argv)

    if args.rewrite:
        out = Path(args.output or HERE / "RESULTS.md")
        outcomes = list(load_outcomes(out.with_suffix(".json")).values())
        if not outcomes:
            print(f"no {out.with_suffix('.json')} to rewrite from", file=sys.stderr)
            return 2
        mach = load_machine(out.with_suffix(".json"), out)
        out.write_text(results_md(outcomes, note=args.note or DEFAULT_NOTE, mach=mach))
        print(table(rows(outcomes)))
        print(f"\nwrote {out}")
        return 0
    chosen = [b for b in BENCHES if not args.only or b.name in args.only]
    outcomes = []
    for b in chosen:
        print(f"running {b.script}{' --quick' if args.quick else ''} ...", flush=True)
        if b.name == "calibrate" and args.no_lammps_calibration:
            b = replace(b, full_args=[], needs_trendlines=False)
        o = run_bench(b, quick=args.quick)
        if b.name == "calibrate" and args.no_lammps_calibration:
            o.quick = True  # its LAMMPS figures were not run here
        print(f"  {o.status} in {o.wall_s:.0f} s", flush=True)
        if o.status != "ok" and o.output:
            print("  " + "\n  ".join(o.output.strip().splitlines()[-5:]), flush=True)
        if b.name == "calibrate" and args.calibration:
            fill_from_calibration(o, Path(args.calibration))
        outcomes.append(o)
    print()
    print(table(rows(outcomes)))
    if args.output is None and (not args.only or args.update):
        args.output = str(HERE / "RESULTS.md")
    if not args.no_write and args.output:
        out = Path(args.output)
        store = out.with_suffix(".json")
        if args.update:
            merged = load_outcomes(store)
            merged.update({o.bench.name: o for o in outcomes})
            outcomes = [merged[b.name] for b in BENCHES if b.name in merged]
        save_outcomes(outcomes, store)
        text = results_md(outcomes, note=args.note or DEFAULT_NOTE)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, out)
        print(f"\nwrote {out} (and {store.name}, the figures and outputs as data)")
    return 0 if all(o.status == "ok" for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
