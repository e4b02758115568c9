"""The records of a lab-log session: what each of its three files holds, and
the names and defaults of lab log format 1.1."""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...gauge import pressure_error

SESSION_FILE = "session.toml"
REGULATOR_FILE = "regulator.csv"
TACHOMETER_FILE = "tachometer.csv"
SESSION_FILES = (SESSION_FILE, REGULATOR_FILE, TACHOMETER_FILE)

REGULATOR_COLUMNS = ["time", "added_mass_kg", "pressure_kPa", "note"]
TACHOMETER_COLUMNS = ["No.", "Date", "Time", "RPM"]
OVERLOAD = "OL"  # the tachometer's "no valid reading"

DEFAULT_PRESSURE_RESOLUTION = 50.0  # [kPa]
DEFAULT_RPM_RESOLUTION = 0.1  # [1/min]
DEFAULT_RPM_MAX = 99999.0  # [1/min] the tachometer's display range (format 1.1)
UTF8_BOM = b"\xef\xbb\xbf"  # a file may start with it (format 1.1); readers ignore it


@dataclass
class SessionMeta:
    """What ``session.toml`` says about one session."""

    moisture_content: float  # [percent], wet basis
    run: int
    date: _dt.date
    ambient_temperature: float | None = None  # [degC]
    material: str = ""
    operator: str = ""
    notes: str = ""
    pressure_resolution: float = DEFAULT_PRESSURE_RESOLUTION  # [kPa]
    rpm_resolution: float = DEFAULT_RPM_RESOLUTION  # [1/min]
    rpm_max: float = DEFAULT_RPM_MAX  # [1/min] a reading above it is an error

    @property
    def pressure_error(self) -> float:
        """Reading error of the gauge [kPa] (:func:`sandcal.gauge.pressure_error`)."""
        return pressure_error(self.pressure_resolution)


@dataclass
class Steps:
    """The lab sheet: one row per regulator setting, in time order.

    ``line`` holds the 1-based line number in the file of each row.
    """

    time: np.ndarray  # datetime64[ns]
    mass: np.ndarray  # [kg] cumulative added mass
    pressure: np.ndarray  # [kPa] gauge reading
    note: list[str] = field(default_factory=list)
    line: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time)


@dataclass
class Readings:
    """The tachometer export. ``rpm`` is NaN where the device showed ``OL``.

    The reading in row ``i`` sits on line ``i + 2`` of the file.
    """

    time: np.ndarray  # datetime64[ns]
    rpm: np.ndarray  # float64 [1/min]
    number: np.ndarray  # int64, the device's running index

    def __len__(self) -> int:
        return len(self.time)

    @property
    def overload(self) -> np.ndarray:
        """True where the device showed no valid reading (``OL``)."""
        return np.isnan(self.rpm)


@dataclass
class SessionLog:
    """One parsed session folder."""

    folder: Path
    meta: SessionMeta
    steps: Steps
    readings: Readings | None
    sha256: dict[str, str] = field(default_factory=dict)  # file name -> hex digest
