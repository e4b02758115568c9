"""Reading the stage outputs for the report, and writing the page.

The report works with whatever stages have run, so every input is optional:
:func:`read_stages` returns ``None`` for a file that does not exist, and a
clear :class:`~sandcal.errors.InputError` for one that exists but cannot be
read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from .atomic import write_text_atomic
from .checksum import sha256_file

#: The stage outputs the report reads, relative to the processed folder.
STAGE_FILES = {
    "experiments": "experiments.nc",
    "trendlines": "trendlines.nc",
    "calibration": "calibration.nc",
}

#: Where the page goes, relative to the processed folder.
REPORT_PATH = Path("report") / "index.html"


@dataclass
class Stages:
    """The stage Datasets found in a processed folder (``None`` where absent)."""

    experiments: object = None
    trendlines: object = None
    calibration: object = None
    #: file name -> sha256 of each file read
    sha256: dict[str, str] = field(default_factory=dict)
    #: the study's Table 4 from ``labdata/`` (a DataFrame), shown for comparison
    published_table4: object = None
    #: per moisture, the calibrated run at the middle point with its series and
    #: snapshot (:func:`sandcal.io.model_runs.find_model_runs`)
    model_runs: list = field(default_factory=list)


def _readers():
    from .calibration import open_calibration
    from .experiments import open_experiments
    from .trendlines import open_trendlines

    return {
        "experiments": open_experiments,
        "trendlines": open_trendlines,
        "calibration": open_calibration,
    }


def read_stages(processed: str | os.PathLike, labdata: str | os.PathLike | None = None) -> Stages:
    """Read every stage output present in *processed*.

    Parameters
    ----------
    processed : path
        The processed folder (``processed/`` by default in the CLI).
    labdata : path, optional
        The ``labdata/`` folder; its Table 4 is read when present.
    """
    processed = Path(processed)
    if not processed.is_dir():
        raise InputError("processed folder does not exist", file=processed)
    stages = Stages()
    readers = _readers()
    for attr, name in STAGE_FILES.items():
        path = processed / name
        if path.is_file():
            # each stage's own reader checks the file against its schema
            setattr(stages, attr, readers[attr](path))
            stages.sha256[name] = sha256_file(path)
    if stages.calibration is not None:
        from .model_runs import find_model_runs

        stages.model_runs = find_model_runs(stages.calibration, processed)
    if labdata is not None:
        from .labdata import FILES, read_table

        table4 = Path(labdata) / FILES["rpm700"]
        if table4.is_file():
            stages.published_table4 = read_table(table4)
            stages.sha256[f"labdata/{table4.name}"] = sha256_file(table4)
    return stages


def write_report(html: str, processed: str | os.PathLike) -> Path:
    """Write the page to ``<processed>/report/index.html``, replacing it atomically."""
    return write_text_atomic(Path(processed) / REPORT_PATH, html)
