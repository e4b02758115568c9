"""The whole pipeline in one process, as `sandcal demo` runs it, with the
analytic stand-in in place of LAMMPS."""

import hashlib
import shutil
import warnings
from pathlib import Path

import pytest
import xarray as xr

from sandcal import cli

ROOT = Path(__file__).resolve().parents[1]


def _tree_hash(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.mark.slow
def test_demo_runs_every_stage_and_leaves_raw_alone(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "raw", tmp_path / "raw")
    shutil.copytree(ROOT / "labdata", tmp_path / "labdata")
    monkeypatch.chdir(tmp_path)
    before = _tree_hash(tmp_path / "raw")
    errors_before = [f for f in warnings.filters if f[0] == "error"]

    assert cli.main(["demo", "--simulator", "standin", "--workers", "1"]) == 0

    # no stage may leave warnings turned into errors behind (ingest parses in
    # threads, where warnings.catch_warnings is not safe)
    assert [f for f in warnings.filters if f[0] == "error"] == errors_before
    assert _tree_hash(tmp_path / "raw") == before
    processed = tmp_path / "processed"
    for name in ["experiments.nc", "trendlines.nc", "calibration.nc", "report/index.html"]:
        assert (processed / name).is_file(), name
    with xr.open_dataset(processed / "calibration.nc") as cal:
        assert "period" in cal and cal["period"].attrs.get("units") == "s"
    html = (processed / "report" / "index.html").read_text()
    assert "<img" in html
