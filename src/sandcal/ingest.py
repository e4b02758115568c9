"""Assemble parsed lab-log sessions into the experiments dataset.

The pure functions here take parsed sessions (:class:`sandcal.io.rawlogs.SessionLog`)
and return arrays or an :class:`xarray.Dataset`; they never see a path.
:func:`ingest_folder` is the one entry point of ``sandcal ingest``: it hands
the paths to :mod:`sandcal.io` and streams the result into
``experiments.nc``, one session at a time, so that memory stays well below
the size of the dense ``rpm`` array.

Rules
-----
* A tachometer reading belongs to the step (lab-sheet row) whose time window
  holds it: ``step = searchsorted(step_times, reading_time, side="right") - 1``.
  A reading at exactly a step's start time belongs to that step.
* Readings before the first step are left out and reported.
* The repeats of a step are numbered 1, 2, ... in time order.
* When the operator set the same (mass, pressure) twice in one session (for
  example re-set the gauge), the readings of the later step are appended to
  the earlier ones as further repeats (numbered on), and the summary reports
  it. Nothing is thrown away.
* Steps with different masses within a session are the normal case (the mass
  is cumulative); every (mass, pressure) a session ran becomes a cell.
* A session that adds no valid reading (a tachometer export with only its
  header, every reading before the first step, or every reading ``OL``) is
  ingested, and the summary warns about it by folder name.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import json
import logging
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from . import __version__
from . import schema as S
from .errors import InputError
from .io import rawlogs
from .io.checksum import sha256_bytes
from .io.rawlogs import Readings, SessionLog, Steps

log = logging.getLogger(__name__)

EXPECTED_REPEATS = 5  # the lab's nominal number of readings per step (for the summary only)


# --------------------------------------------------------------------------
# one session
# --------------------------------------------------------------------------
@dataclass
class Assigned:
    """The readings of one session, assigned to (mass, pressure, repeat) cells.

    Arrays of the kept readings (time order): ``mass`` [kg], ``pressure``
    [kPa], ``repeat`` (1-based), ``rpm`` [1/min] and ``time``.
    """

    mass: np.ndarray
    pressure: np.ndarray
    repeat: np.ndarray
    rpm: np.ndarray
    time: np.ndarray
    n_readings: int  # rows in the tachometer export
    n_before_first_step: int
    step_counts: np.ndarray  # readings per lab-sheet row
    repeated_cells: list[tuple[float, float, int]] = field(default_factory=list)
    # (mass, pressure, number of lab-sheet rows) for cells set more than once

    @property
    def n_overload(self) -> int:
        return int(np.isnan(self.rpm).sum())


def assign_readings(steps: Steps, readings: Readings) -> Assigned:
    """Assign each tachometer reading to its step, cell and repeat number.

    Parameters
    ----------
    steps : Steps
        The lab sheet (strictly increasing times).
    readings : Readings
        The tachometer export (non-decreasing times).

    Returns
    -------
    Assigned
    """
    n = len(readings)
    step = np.searchsorted(steps.time, readings.time, side="right") - 1
    before = step < 0
    n_before = int(before.sum())
    # times are sorted, so the readings before the first step come first
    keep = slice(n_before, None)
    step = step[keep]
    rpm = readings.rpm[keep]
    time = readings.time[keep]

    um, mi = np.unique(steps.mass, return_inverse=True)
    up, pi = np.unique(steps.pressure, return_inverse=True)
    code = mi.ravel().astype(np.int64) * up.size + pi.ravel()
    ucode, cell_of_step, rows_per_cell = np.unique(code, return_inverse=True, return_counts=True)
    cell_of_step = cell_of_step.ravel()
    cells = np.stack([um[ucode // up.size], up[ucode % up.size]], axis=1)
    cell = cell_of_step[step]
    # repeat number: rank of each reading within its cell, in time order
    if (rows_per_cell == 1).all():  # each cell set once: rank within the step
        starts = np.searchsorted(step, np.arange(len(steps)))
        repeat = np.arange(step.size) - starts[step] + 1
    else:
        order = np.argsort(cell, kind="stable")
        sorted_cell = cell[order]
        first = np.r_[0, np.flatnonzero(np.diff(sorted_cell)) + 1]
        group_start = np.repeat(first, np.diff(np.r_[first, sorted_cell.size]))
        repeat = np.empty(cell.size, dtype=np.int64)
        repeat[order] = np.arange(cell.size) - group_start + 1

    repeated = [
        (float(cells[k, 0]), float(cells[k, 1]), int(rows_per_cell[k]))
        for k in np.flatnonzero(rows_per_cell > 1)
    ]
    return Assigned(
        mass=cells[cell, 0],
        pressure=cells[cell, 1],
        repeat=repeat,
        rpm=rpm,
        time=time,
        n_readings=n,
        n_before_first_step=n_before,
        step_counts=np.bincount(step, minlength=len(steps)),
        repeated_cells=repeated,
    )


def session_block(
    assigned: Assigned, mass: np.ndarray, pressure: np.ndarray, n_repeat: int
) -> tuple[np.ndarray, np.ndarray]:
    """Dense ``(mass, pressure, repeat)`` arrays of rpm [1/min] and reading time.

    *mass* and *pressure* are the campaign's coordinates; every value of the
    session must be among them. Cells without a reading are NaN / NaT.
    """
    mi = np.searchsorted(mass, assigned.mass)
    pi = np.searchsorted(pressure, assigned.pressure)
    ri = assigned.repeat - 1
    rpm = np.full((mass.size, pressure.size, n_repeat), np.nan)
    t = np.full((mass.size, pressure.size, n_repeat), np.datetime64("NaT"), "datetime64[ns]")
    rpm[mi, pi, ri] = assigned.rpm
    t[mi, pi, ri] = assigned.time
    return rpm, t


@dataclass
class CompactSteps:
    """A lab sheet kept small while the other sessions are read: the times, and
    codes into the session's distinct masses and pressures (same interface as
    :class:`~sandcal.io.rawlogs.Steps` for :func:`assign_readings`)."""

    time: np.ndarray
    mass_values: np.ndarray
    mass_code: np.ndarray
    pressure_values: np.ndarray
    pressure_code: np.ndarray

    @classmethod
    def of(cls, steps: Steps) -> CompactSteps:
        mv, mc = np.unique(steps.mass, return_inverse=True)
        pv, pc = np.unique(steps.pressure, return_inverse=True)
        return cls(
            steps.time,
            mv,
            mc.ravel().astype(np.min_scalar_type(max(mv.size - 1, 0))),
            pv,
            pc.ravel().astype(np.min_scalar_type(max(pv.size - 1, 0))),
        )

    @property
    def mass(self) -> np.ndarray:
        return self.mass_values[self.mass_code]

    @property
    def pressure(self) -> np.ndarray:
        return self.pressure_values[self.pressure_code]

    def __len__(self) -> int:
        return len(self.time)


# --------------------------------------------------------------------------
# the campaign
# --------------------------------------------------------------------------
def check_unique_sessions(logs: list[SessionLog], display=None) -> None:
    """Raise :class:`InputError` naming both folders if two sessions share (moisture, run)."""
    seen: dict[tuple[float, int], SessionLog] = {}
    for lg in logs:
        key = (lg.meta.moisture_content, lg.meta.run)
        if key in seen:
            a, b = seen[key].folder, lg.folder
            raise InputError(
                f"two sessions have moisture_content {key[0]:g} % and run {key[1]}: "
                f"'{a}' and '{b}'",
                file=b / rawlogs.SESSION_FILE,
                line=1,
                value=f"{a}",
            )
        seen[key] = lg


def campaign_coords(logs: list[SessionLog]) -> dict[str, np.ndarray]:
    """Sorted moisture [percent], mass [kg], pressure [kPa] and run seen in *logs*."""

    def distinct(steps, name):
        values = getattr(steps, f"{name}_values", None)
        return values if values is not None else np.unique(getattr(steps, name))

    return {
        S.MOISTURE: np.unique([lg.meta.moisture_content for lg in logs]).astype(float),
        S.MASS: np.unique(np.concatenate([distinct(lg.steps, "mass") for lg in logs])).astype(
            float
        ),
        S.PRESSURE: np.unique(
            np.concatenate([distinct(lg.steps, "pressure") for lg in logs])
        ).astype(float),
        S.RUN: np.unique([lg.meta.run for lg in logs]).astype(np.int64),
    }


def session_table(logs: list[SessionLog], coords, folder_names=None) -> xr.Dataset:
    """Per-session variables on ``(moisture, run)`` plus the coordinates (no repeat dim).

    ``folder_names`` maps each log's folder to the text stored in
    ``source_folder`` (default: the folder path as given).
    """
    nm, nr = coords[S.MOISTURE].size, coords[S.RUN].size
    date = np.full((nm, nr), np.datetime64("NaT"), "datetime64[ns]")
    temp = np.full((nm, nr), np.nan)
    pressure_error = np.full((nm, nr), np.nan)
    rres = np.full((nm, nr), np.nan)
    rmax = np.full((nm, nr), np.nan)
    folder = np.full((nm, nr), "", dtype=object)
    material = np.full((nm, nr), "", dtype=object)
    operator = np.full((nm, nr), "", dtype=object)
    for lg in logs:
        i = int(np.searchsorted(coords[S.MOISTURE], lg.meta.moisture_content))
        j = int(np.searchsorted(coords[S.RUN], lg.meta.run))
        date[i, j] = np.datetime64(lg.meta.date, "ns")
        if lg.meta.ambient_temperature is not None:
            temp[i, j] = lg.meta.ambient_temperature
        pressure_error[i, j] = lg.meta.pressure_error
        rres[i, j] = lg.meta.rpm_resolution
        rmax[i, j] = lg.meta.rpm_max
        folder[i, j] = str(folder_names[lg.folder]) if folder_names else str(lg.folder)
        material[i, j] = lg.meta.material
        operator[i, j] = lg.meta.operator
    dims = (S.MOISTURE, S.RUN)
    ds = xr.Dataset(
        {
            "pressure_error": (dims, pressure_error),
            "session_date": (dims, date),
            "ambient_temperature": (dims, temp),
            "source_folder": (dims, folder.astype(str)),
            "rpm_resolution": (
                dims,
                rres,
                {"units": S.RPM_UNITS, "long_name": "tachometer resolution"},
            ),
            "rpm_max": (
                dims,
                rmax,
                {
                    "units": S.RPM_UNITS,
                    "long_name": "top of the tachometer's range ([instruments] rpm_max)",
                },
            ),
            "material": (dims, material.astype(str), {"long_name": "material tested"}),
            "operator": (dims, operator.astype(str), {"long_name": "operator of the session"}),
        },
        coords={k: (k, v) for k, v in coords.items()},
    )
    return S.annotate(ds, S.EXPERIMENTS)


def provenance(logs: list[SessionLog], *, command: str, names=None) -> dict[str, str]:
    """Global attributes: sandcal version, command, creation time, sha256 of every source file."""
    sha = {}
    for lg in logs:
        base = names[lg.folder] if names else lg.folder.name
        for fname, digest in sorted(lg.sha256.items()):
            sha[f"{base}/{fname}"] = digest
    return {
        "title": "Lab rpm readings of the sand-stirring impeller rig",
        "Conventions": "CF-1.8",
        "sandcal_version": __version__,
        "command": command,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "source_sha256": json.dumps(sha, sort_keys=True),
        "lab_log_format": "1.1",
    }


def experiments_dataset(logs: list[SessionLog], *, command: str = "sandcal.ingest") -> xr.Dataset:
    """The experiments dataset of parsed sessions, in memory.

    Parameters
    ----------
    logs : list of SessionLog
        Parsed sessions with their readings.

    Returns
    -------
    xarray.Dataset
        As ``processed/experiments.nc`` (see ``schema.EXPERIMENTS``).
    """
    check_unique_sessions(logs)
    coords = campaign_coords(logs)
    assigned = [assign_readings(lg.steps, lg.readings) for lg in logs]
    n_rep = max([int(a.repeat.max()) if a.repeat.size else 0 for a in assigned] + [1])
    shape = tuple(coords[d].size for d in S.EXPERIMENT_DIMS[:4]) + (n_rep,)
    rpm = np.full(shape, np.nan)
    t = np.full(shape, np.datetime64("NaT"), "datetime64[ns]")
    for lg, a in zip(logs, assigned, strict=True):
        i = int(np.searchsorted(coords[S.MOISTURE], lg.meta.moisture_content))
        j = int(np.searchsorted(coords[S.RUN], lg.meta.run))
        r, tt = session_block(a, coords[S.MASS], coords[S.PRESSURE], n_rep)
        rpm[i, :, :, j, :] = r
        t[i, :, :, j, :] = tt
    ds = session_table(logs, coords, folder_names={lg.folder: lg.folder.name for lg in logs})
    ds["rpm"] = (S.EXPERIMENT_DIMS, rpm)
    ds["reading_time"] = (S.EXPERIMENT_DIMS, t)
    ds = ds.assign_coords({S.REPEAT: (S.REPEAT, np.arange(1, n_rep + 1))})
    ds.attrs.update(provenance(logs, command=command))
    return S.annotate(ds, S.EXPERIMENTS)


# --------------------------------------------------------------------------
# the summary
# --------------------------------------------------------------------------
@dataclass
class IngestSummary:
    """What an ingest read, kept and left out."""

    sessions: int = 0
    readings: int = 0
    overload: int = 0
    stalled: int = 0
    before_first_step: list[tuple[str, int]] = field(default_factory=list)
    odd_steps: list[tuple[str, float, float, int]] = field(default_factory=list)
    repeated_cells: list[tuple[str, float, float, int]] = field(default_factory=list)
    empty_sessions: list[tuple[str, str]] = field(default_factory=list)  # (folder, why)
    cells: int = 0
    cells_missing: int = 0
    kept: int = 0
    shape: tuple[int, ...] = ()
    output: str = ""
    expected_repeats: int = EXPECTED_REPEATS

    def add(self, name: str, steps: Steps, a: Assigned) -> None:
        self.sessions += 1
        self.readings += a.n_readings
        self.kept += int(a.rpm.size)
        self.overload += a.n_overload
        self.stalled += int((a.rpm == 0).sum())
        if a.n_before_first_step:
            self.before_first_step.append((name, a.n_before_first_step))
        odd = np.flatnonzero(a.step_counts != self.expected_repeats)
        for k in odd:
            self.odd_steps.append(
                (name, float(steps.mass[k]), float(steps.pressure[k]), int(a.step_counts[k]))
            )
        for m, p, rows in a.repeated_cells:
            self.repeated_cells.append((name, m, p, rows))
        if a.n_readings == 0:
            self.empty_sessions.append((name, f"{rawlogs.TACHOMETER_FILE} holds only its header"))
        elif a.rpm.size == 0:
            self.empty_sessions.append(
                (name, f"all {a.n_readings} readings are before the first lab-sheet row")
            )
        elif a.n_overload == a.rpm.size:
            self.empty_sessions.append((name, f"all {a.rpm.size} readings are OL"))

    def lines(self, max_list: int = 10) -> list[str]:
        """The summary as text lines for a person."""
        left = sum(n for _, n in self.before_first_step)
        out = [
            f"sessions: {self.sessions}",
            f"readings: {self.readings} ({self.overload} OL = no valid reading, stored as NaN; "
            f"{self.stalled} stalled = 0.0 rpm)",
            f"dims (moisture, mass, pressure, run, repeat): {self.shape}; "
            f"{self.cells_missing} of {self.cells} values have no reading (NaN)",
            f"steps with other than {self.expected_repeats} readings: {len(self.odd_steps)}",
        ]
        if self.empty_sessions:
            out.append(
                f"warning: {len(self.empty_sessions)} session(s) without a single valid reading:"
            )
            out += [f"  {name}: {why}" for name, why in self.empty_sessions]
        for name, m, p, c in self.odd_steps[:max_list]:
            out.append(f"  {name}: {m:g} kg, {p:g} kPa: {c} readings")
        if len(self.odd_steps) > max_list:
            out.append(f"  ... and {len(self.odd_steps) - max_list} more")
        if self.repeated_cells:
            out.append(
                f"(mass, pressure) set more than once in a session: {len(self.repeated_cells)} "
                "(later readings appended as further repeats)"
            )
            for name, m, p, rows in self.repeated_cells[:max_list]:
                out.append(f"  {name}: {m:g} kg, {p:g} kPa: {rows} lab-sheet rows")
        out.append(f"readings left out: {left}")
        for name, n in self.before_first_step[:max_list]:
            out.append(f"  {name}: {n} before the first lab-sheet row")
        if len(self.before_first_step) > max_list:
            out.append(f"  ... and {len(self.before_first_step) - max_list} more sessions")
        if self.output:
            out.append(f"wrote {self.output}")
        return out


# --------------------------------------------------------------------------
# the command's entry point
# --------------------------------------------------------------------------
def ingest_folder(
    raw_dir,
    dest,
    *,
    command: str = "sandcal ingest",
    expected_repeats: int = EXPECTED_REPEATS,
    show_progress: bool = True,
    workers: int = 2,
) -> IngestSummary:
    """Read every session folder of *raw_dir* and write *dest* (experiments.nc).

    The lab sheets and session files are read first (they fix the
    coordinates); then each tachometer export is read, assigned and written
    into its slab of the file, and dropped. The output is written to a
    temporary file and moved over *dest* only when everything succeeded: on
    bad input (:class:`InputError`) nothing is written and a previous *dest*
    stays intact.

    Returns
    -------
    IngestSummary
    """
    from .io import experiments as ioexp
    from .progress import progress

    hide = None if show_progress else True
    raw_dir = Path(raw_dir)
    folders = rawlogs.find_sessions(raw_dir)

    def lab_sheet(folder):
        """Read one session.toml and regulator.csv (runs in a worker thread)."""
        lg = rawlogs.read_session(folder, readings=False, display=folder)
        lg.steps = CompactSteps.of(lg.steps)  # small while the tachometer files are read
        return lg

    with ThreadPoolExecutor(workers) as pool:
        logs = list(
            progress(
                pool.map(lab_sheet, folders),
                total=len(folders),
                desc="lab sheets",
                unit="session",
                disable=hide,
            )
        )
    check_unique_sessions(logs)
    coords = campaign_coords(logs)
    names = {lg.folder: lg.folder.relative_to(raw_dir).as_posix() for lg in logs}
    table = session_table(logs, coords, folder_names=names)
    summary = IngestSummary(expected_repeats=expected_repeats)
    mass_c, pres_c = coords[S.MASS], coords[S.PRESSURE]

    def load(lg):
        """Read, hash, parse and assign one tachometer export (runs in a worker thread)."""
        path = lg.folder / rawlogs.TACHOMETER_FILE
        data = path.read_bytes()
        digest = sha256_bytes(data)
        readings = rawlogs.parse_tachometer(data, file=path, rpm_max=lg.meta.rpm_max)
        del data
        a = assign_readings(lg.steps, readings)
        n_rep = int(a.repeat.max()) if a.repeat.size else 0
        block = session_block(a, mass_c, pres_c, n_rep) if n_rep else None
        return digest, a, block

    with ioexp.ExperimentsWriter(dest, table) as writer, ThreadPoolExecutor(workers) as pool:
        bar = progress(total=len(logs), desc="tachometer", unit="session", disable=hide)
        pending = deque()
        todo = iter(logs)
        for lg in itertools.islice(todo, 2 * workers):
            pending.append((lg, pool.submit(load, lg)))
        while pending:
            lg, fut = pending.popleft()
            digest, a, block = fut.result()
            nxt = next(todo, None)
            if nxt is not None:
                pending.append((nxt, pool.submit(load, nxt)))
            lg.sha256[rawlogs.TACHOMETER_FILE] = digest
            i = int(np.searchsorted(coords[S.MOISTURE], lg.meta.moisture_content))
            j = int(np.searchsorted(coords[S.RUN], lg.meta.run))
            if block is not None:
                writer.write_session(i, j, *block)
            summary.add(names[lg.folder], lg.steps, a)
            bar.update(1)
        bar.close()
        attrs = provenance(logs, command=command, names=names)
        attrs["raw_folder"] = str(raw_dir)
        writer.finish(attrs)
        summary.shape = writer.shape
        summary.cells = int(np.prod(writer.shape))
        summary.cells_missing = summary.cells - summary.kept
    summary.output = str(dest)
    log.debug(
        "ingested %d readings from %d sessions into %s", summary.readings, summary.sessions, dest
    )
    return summary
