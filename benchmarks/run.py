"""Run every sandcal benchmark and print one table: figure | measured | goal.

    .venv/bin/python benchmarks/run.py            # everything (the calibration takes a while)
    .venv/bin/python benchmarks/run.py --quick    # shortened runs, for a quick look
    .venv/bin/python benchmarks/run.py --only fit # one benchmark (ingest, fit, dem, calibrate)

Each benchmark is its own script in this folder (``bench_<name>.py``), run in a
subprocess exactly as a user would run it; this script reads the figures from
what it prints. The table, the machine (CPU count and model, Python and LAMMPS
versions), the date and every script's own output are written to
``benchmarks/RESULTS.md`` (``--output`` to change).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent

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

    def find(self, output: str) -> float | None:
        for pat in self.patterns:
            hits = list(re.finditer(pat, output, re.IGNORECASE | re.MULTILINE))
            if hits:
                m = hits[-1] if self.last else hits[0]
                return parse_number(m.group(1), (m.group(2) or "") if m.lastindex >= 2 else "")
        return None


@dataclass
class Bench:
    name: str
    script: str
    figures: list[Figure]
    quick_args: list[str] = field(default_factory=lambda: ["--quick"])
    timeout_s: float = 3600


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
            ),
            Figure(
                "ingest, peak memory",
                [rf"peak[^\n]*?{_NUM}\s*MB", rf"peak[^\n]*?{_NUM}\s*MiB"],
                "MB",
            ),
        ],
    ),
    Bench(
        "fit",
        "bench_fit.py",
        [
            Figure(
                "fit, OLS",
                [rf"OLS[^\n]*?{_NUM}\s*lines\s*/\s*s", rf"{_NUM}\s*lines\s*/\s*s[^\n]*OLS"],
                "lines/s",
                "≥ 100k lines/s",
                _ge(1e5),
            ),
            Figure(
                "fit, errors-in-variables",
                [
                    rf"(?:ODR|York|EIV)[^\n]*?{_NUM}\s*lines\s*/\s*s",
                    rf"{_NUM}\s*lines\s*/\s*s[^\n]*(?:ODR|York|EIV)",
                ],
                "lines/s",
            ),
        ],
    ),
    Bench(
        "dem",
        "bench_dem.py",
        [
            Figure(
                "overhead vs bare `lmp`",
                [rf"overhead[^\n]*?{_NUM}\s*(?:x|×)?", rf"ratio[^\n]*?{_NUM}"],
                "×",
                "≤ 1.05×",
                _le(1.05),
                fmt="{:.3f}",
            ),
            Figure(
                "atom-steps/s, 1 MPI rank",
                [rf"1 rank[^\n]*?{_NUM}\s*atom-steps", rf"np\s*=?\s*1[^\n]*?{_NUM}\s*atom-steps"],
                "atom-steps/s",
            ),
            Figure(
                "atom-steps/s, 2 MPI ranks",
                [rf"2 ranks[^\n]*?{_NUM}\s*atom-steps", rf"np\s*=?\s*2[^\n]*?{_NUM}\s*atom-steps"],
                "atom-steps/s",
            ),
        ],
    ),
    Bench(
        "calibrate",
        "bench_calibrate.py",
        [
            Figure(
                "DEM runs per calibration",
                [rf"DEM runs[^\n]*?{_NUM}", rf"{_NUM}\s*DEM runs", rf"runs[^\n]*?{_NUM}"],
                "runs",
                "≤ 40",
                _le(40),
                fmt="{:.0f}",
            ),
            Figure(
                "fast calibration, wall time",
                [rf"wall[^\n]*?{_NUM}\s*min", rf"{_NUM}\s*min"],
                "min",
                "≤ 30 min on 2 cores",
                _le(30),
                fmt="{:.1f}",
            ),
        ],
        timeout_s=3 * 3600,
    ),
]


@dataclass
class Outcome:
    bench: Bench
    status: str  # ok, failed, missing, timeout
    output: str = ""
    wall_s: float = 0.0
    values: dict = field(default_factory=dict)


def run_bench(bench: Bench, *, quick: bool, python: str = sys.executable) -> Outcome:
    """Run one benchmark script and read its figures from its output."""
    script = HERE / bench.script
    if not script.is_file():
        return Outcome(bench, "missing", f"{script.name} does not exist yet")
    cmd = [python, str(script), *(bench.quick_args if quick else [])]
    env = dict(os.environ, SANDCAL_NO_PROGRESS="1", MPLBACKEND="Agg")
    t0 = time.perf_counter()
    try:
        res = subprocess.run(
            cmd, capture_output=True, text=True, timeout=bench.timeout_s, env=env, cwd=HERE.parent
        )
    except subprocess.TimeoutExpired as exc:
        out = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else exc.stdout or ""
        return Outcome(bench, "timeout", out, time.perf_counter() - t0)
    if quick and res.returncode == 2 and "unrecognized arguments" in res.stderr:
        return run_bench(
            Bench(bench.name, bench.script, bench.figures, [], bench.timeout_s), quick=False
        )
    wall = time.perf_counter() - t0
    output = res.stdout + ("\n" + res.stderr if res.stderr.strip() else "")
    status = "ok" if res.returncode == 0 else f"failed (exit {res.returncode})"
    values = {f.name: f.find(res.stdout) for f in bench.figures}
    return Outcome(bench, status, output, wall, values)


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
        "LAMMPS (PyPI wheel)": lammps,
        "sandcal": sandcal,
    }


def rows(outcomes: list[Outcome]) -> list[tuple[str, str, str, str]]:
    """(figure, measured, goal, met) for every figure of every benchmark run."""
    out = []
    for o in outcomes:
        for f in o.bench.figures:
            v = o.values.get(f.name)
            if v is None:
                measured = "not run" if o.status == "missing" else f"not found ({o.status})"
                met = ""
            else:
                measured = f"{f.fmt.format(v)} {f.unit}"
                met = "" if f.ok is None else ("yes" if f.ok(v) else "**no**")
            out.append((f.name, measured, f.goal or "–", met))
    return out


def table(rows_: list[tuple[str, ...]], header=("figure", "measured", "goal", "met")) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows_]
    return "\n".join(lines)


def results_md(outcomes: list[Outcome], *, quick: bool, when: dt.datetime, note: str = "") -> str:
    mach = machine()
    parts = [
        "# sandcal benchmark results",
        "",
        f"Measured {when:%Y-%m-%d %H:%M} UTC with `python benchmarks/run.py"
        f"{' --quick' if quick else ''}`. Each figure sits beside its goal.",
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
            f"### {o.bench.name} (`benchmarks/{o.bench.script}`): {o.status}, {o.wall_s:.0f} s",
            "",
            "```",
            o.output.strip()[-6000:] or "(no output)",
            "```",
            "",
        ]
    return "\n".join(parts)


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
    ap.add_argument("--note", default="", help="a paragraph added under the machine")
    args = ap.parse_args(argv)

    chosen = [b for b in BENCHES if not args.only or b.name in args.only]
    outcomes = []
    for b in chosen:
        print(f"running {b.script}{' --quick' if args.quick else ''} ...", flush=True)
        o = run_bench(b, quick=args.quick)
        print(f"  {o.status} in {o.wall_s:.0f} s", flush=True)
        if o.status != "ok" and o.output:
            print("  " + "\n  ".join(o.output.strip().splitlines()[-5:]), flush=True)
        outcomes.append(o)
    print()
    print(table(rows(outcomes)))
    if args.output is None and not args.only:
        args.output = str(HERE / "RESULTS.md")
    if not args.no_write and args.output:
        text = results_md(outcomes, quick=args.quick, when=dt.datetime.now(dt.UTC), note=args.note)
        out = Path(args.output)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, out)
        print(f"\nwrote {out}")
    return 0 if all(o.status == "ok" for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
