"""From a run's output files to one :class:`~sandcal.seam.SimResult` per stage.

A run writes one time series (``series.dat``, a ``fix ave/time`` file with a
``stage`` column) and a log in which each finished stage prints
``SANDCAL_STAGE_DONE k from <step> to <step> steady <0|1>``. Here the series
is cut into its stages, each stage's time counted from its own start, and the
steady-state rule (:mod:`.steady`) decides each stage's result.
"""

from __future__ import annotations

import math
import signal
from pathlib import Path

import numpy as np
import xarray as xr

from ..seam import SimResult
from . import engine
from .stages import Span
from .steady import SteadyRule, correlation_check, mser_truncation, steady_state, window_stats

SERIES_VARS = {
    # column in series.dat -> (netCDF name, units, long_name)
    "rpm": ("rpm", "1/min", "impeller shaft speed"),
    "T_motor": ("motor_torque", "N m", "air-motor torque on the shaft"),
    "T_sand": ("sand_torque", "N m", "resistance torque of the sand on the impeller"),
    "T_fric": ("friction_torque", "N m", "bearing friction torque"),
    "power": ("power", "W", "motor shaft power"),
    "ke": ("kinetic_energy", "J", "kinetic energy of sand and impeller"),
}


def series_dataset(
    names: list[str], data: np.ndarray, dt: float, first_step: int = 0
) -> xr.Dataset:
    """Time series Dataset from the columns of ``series.dat``.

    Parameters
    ----------
    names : list of str
        Column names (``TimeStep`` first).
    data : ndarray
        Rows of ``series.dat``.
    dt : float
        Time step [s].
    first_step : int
        Step at which the time counts from 0 (a stage's first step).
    """
    col = {n: i for i, n in enumerate(names)}
    steps = data[:, col["TimeStep"]]
    time_s = (steps - first_step) * dt
    ds = xr.Dataset(
        coords={"time": ("time", time_s, {"units": "s", "long_name": "simulated time"})}
    )
    ds["step"] = ("time", steps.astype(np.int64), {"units": "1", "long_name": "time step"})
    if "stage" in col:
        ds["stage"] = (
            "time",
            np.rint(data[:, col["stage"]]).astype(np.int64),
            {"units": "1", "long_name": "stage of the run (one drive each)"},
        )
    for src, (name, units, long_name) in SERIES_VARS.items():
        ds[name] = ("time", data[:, col[src]], {"units": units, "long_name": long_name})
    if first_step:
        ds["time"].attrs["long_name"] = "simulated time since the start of the stage"
    return ds


def stage_rows(names: list[str], data: np.ndarray, span: Span) -> np.ndarray:
    """Rows of *data* that belong to stage *span* (steps ``(first, last]``)."""
    col = {n: i for i, n in enumerate(names)}
    steps = data[:, col["TimeStep"]]
    rows = data[(steps > span.first) & (steps <= span.last)]
    if "stage" in col and rows.size and not np.all(np.rint(rows[:, col["stage"]]) == span.index):
        raise ValueError(f"series rows of stage {span.index} carry another stage number")
    return rows


def bad_series(data: np.ndarray, rpm: np.ndarray, w0: float) -> str | None:
    """Why a stage's series is not a result of a sane run, or None."""
    w0_rpm = w0 * 60 / (2 * math.pi)
    if not np.all(np.isfinite(data)):
        return "NaN or inf in the time series (numerical blow-up; time step too large?)"
    if np.nanmax(np.abs(rpm)) > 1.5 * w0_rpm + 1.0:
        return (
            f"impeller at {np.nanmax(np.abs(rpm)):.0f} rpm, above the motor's free speed "
            f"{w0_rpm:.0f} rpm: energy not conserved (time step too large?)"
        )
    return None


def stage_result(ds: xr.Dataset, rule: SteadyRule, span: Span, base: dict) -> SimResult:
    """The steady state of one stage from its series *ds* (time from the stage start)."""
    t = ds["time"].values
    ss = steady_state(t, ds["rpm"].values, rule)
    torque = {
        var: window_stats(t, ds[var].values, rule, ss.first_batch)
        for var in ("sand_torque", "motor_torque", "friction_torque")
    }
    ds.attrs.update(
        {
            "steady": int(ss.steady),
            "steady_rpm": ss.mean,
            "steady_rpm_se": ss.se,
            "stage": span.index,
        }
    )
    extra = dict(base.pop("extra", {}))
    tau, se_tau = correlation_check(t, ds["rpm"].values, rule, ss.first_batch)
    extra.update(
        {
            "motor_torque_se": torque["motor_torque"][1],
            "t_end": float(t[-1]),
            "window_difference": ss.difference,
            "window_tolerance": ss.tolerance,
            "transient_s": mser_truncation(t, ds["rpm"].values, rule.batch),
            "rpm_tau_s": tau,
            "rpm_se_tau": se_tau,
            "precise": ss.precise,
            "steady_from_s": rule.t_start + ss.first_batch * rule.batch,
        }
    )
    return SimResult(
        status="ok",
        rpm=ss.mean,
        rpm_se=ss.se,
        steady=ss.steady,
        sand_torque=torque["sand_torque"][0],
        sand_torque_se=torque["sand_torque"][1],
        motor_torque=torque["motor_torque"][0],
        friction_torque=torque["friction_torque"][0],
        n_steps=span.last - span.first,
        extra=extra,
        **base,
    )


def loop_times(logtext: str) -> list[float]:
    """Wall time of each ``run`` of a log [s] (LAMMPS' ``Loop time of`` lines)."""
    out = []
    for line in logtext.splitlines():
        if line.startswith("Loop time of "):
            try:
                out.append(float(line.split()[3]))
            except (IndexError, ValueError):
                continue
    return out


class FillFailed(Exception):
    def __init__(self, reason: str, tail: str, interrupted: bool = False):
        super().__init__(reason)
        self.reason, self.tail, self.interrupted = reason, tail, interrupted


def reason(done: engine.Completed, text: str, what: str) -> str:
    """Why a LAMMPS subprocess did not end its deck, in one line."""
    if done.interrupted and not done.timed_out:
        name = signal.Signals(done.signal).name
        return f"{what}: LAMMPS stopped from outside by {name} (mpirun status {done.returncode})"
    for line in text.splitlines():
        if "SANDCAL_ERROR" in line and not line.lstrip().startswith(("print", "if", '"')):
            return line.split("SANDCAL_ERROR", 1)[1].strip()
    if done.timed_out:
        return f"{what}: LAMMPS timed out after {done.wall_s:.0f} s"
    errs = [ln for ln in (done.tail + text.splitlines()) if ln.lstrip().startswith("ERROR")]
    if errs and "table inner cutoff" in errs[0]:
        # two sand spheres closer than half a diameter (the cohesion table's
        # inner end): impossible in a sane run, so a blow-up
        return (
            f"{what}: sand spheres overlap by more than half a diameter "
            "(time step too large or a blow-up; LAMMPS: Pair distance < table inner cutoff)"
        )
    if errs:
        return f"{what}: {' '.join(errs[0].split()[:12])}"
    if done.returncode != 0:
        return f"{what}: LAMMPS exited with status {done.returncode}"
    return f"{what}: LAMMPS stopped before the end of the deck"


def read_text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except FileNotFoundError:
        return ""


def last_line(text: str, marker: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.startswith(marker)]
    return lines[-1] if lines else ""


def jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = jsonable(v)
        elif isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        elif isinstance(v, np.generic):
            out[k] = v.item()
        else:
            out[k] = v
    return out
