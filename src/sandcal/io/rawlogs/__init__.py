"""Read and write lab-log session folders (lab log format, version 1, revision 1.1).

A session folder holds ``session.toml`` (what the operator wrote),
``regulator.csv`` (the lab sheet: one row each time the regulator is set) and
``tachometer.csv`` (the photo tachometer's memory export: one row per
reading). The format is specified in ``docs/raw-log-format.md``; this package
keeps to it exactly and reports every malformed value as an
:class:`~sandcal.errors.InputError` naming the file, the line and the value.

One module per file of a session, one for the records they fill, one for the
folders:

- :mod:`.records`: :class:`SessionMeta`, :class:`Steps`, :class:`Readings`,
  :class:`SessionLog`, the file and column names and the format's defaults;
- :mod:`.session`: ``session.toml``;
- :mod:`.regulator`: ``regulator.csv``, the lab sheet;
- :mod:`.tachometer`: ``tachometer.csv``, the hot path of ``sandcal ingest``;
- :mod:`.folders`: find, read and write session folders and a whole campaign.
"""

from .folders import SYNTH_MARKER, find_sessions, read_session, write_campaign, write_session
from .records import (
    DEFAULT_PRESSURE_RESOLUTION,
    DEFAULT_RPM_MAX,
    DEFAULT_RPM_RESOLUTION,
    OVERLOAD,
    REGULATOR_COLUMNS,
    REGULATOR_FILE,
    SESSION_FILE,
    SESSION_FILES,
    TACHOMETER_COLUMNS,
    TACHOMETER_FILE,
    UTF8_BOM,
    Readings,
    SessionLog,
    SessionMeta,
    Steps,
)
from .regulator import format_regulator, parse_regulator
from .session import format_session_toml, parse_session_toml
from .tachometer import format_tachometer, parse_tachometer

__all__ = [
    "DEFAULT_PRESSURE_RESOLUTION",
    "DEFAULT_RPM_MAX",
    "DEFAULT_RPM_RESOLUTION",
    "OVERLOAD",
    "REGULATOR_COLUMNS",
    "REGULATOR_FILE",
    "SESSION_FILE",
    "SESSION_FILES",
    "SYNTH_MARKER",
    "TACHOMETER_COLUMNS",
    "TACHOMETER_FILE",
    "UTF8_BOM",
    "Readings",
    "SessionLog",
    "SessionMeta",
    "Steps",
    "find_sessions",
    "format_regulator",
    "format_session_toml",
    "format_tachometer",
    "parse_regulator",
    "parse_session_toml",
    "parse_tachometer",
    "read_session",
    "write_campaign",
    "write_session",
]
