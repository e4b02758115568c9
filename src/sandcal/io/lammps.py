"""Reading LAMMPS output files written by the sandcal decks."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def read_ave_time(path: str | os.PathLike) -> tuple[list[str], np.ndarray]:
    """Read a ``fix ave/time`` file (mode scalar).

    The file has ``#`` comment lines, the last of which names the columns
    (``# TimeStep v_rpm ...``), then one row of numbers per output.

    Returns
    -------
    names : list of str
        Column names without the ``v_``/``c_``/``f_`` prefix (first: ``TimeStep``).
    data : ndarray, shape (n_rows, n_columns)
        Rows that parse completely (a truncated last line of a killed run is dropped).
    """
    names: list[str] = []
    rows: list[list[float]] = []
    for line in Path(path).read_text().splitlines():
        if line.startswith("#"):
            parts = line[1:].split()
            if parts and parts[0] == "TimeStep":
                names = [p.split("_", 1)[1] if p[:2] in ("v_", "c_", "f_") else p for p in parts]
            continue
        parts = line.split()
        if not parts:
            continue
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            continue
        if names and len(vals) != len(names):
            continue
        rows.append(vals)
    data = np.array(rows, dtype=float).reshape(len(rows), len(names) if names else 0)
    return names, data
