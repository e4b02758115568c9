"""Every variable and coordinate of every netCDF product carries CF ``units``
and ``long_name`` (issue 12, item 5), on the products of ``sandcal demo
--simulator standin``."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sandcal import cli

ROOT = Path(__file__).resolve().parents[1]
PRODUCTS = ("experiments.nc", "trendlines.nc", "calibration.nc")

pytestmark = pytest.mark.slow


def _is_text(da) -> bool:
    return da.dtype.kind in "OUS"


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    lab = tmp_path_factory.mktemp("lab")
    for folder in ("raw", "labdata"):
        shutil.copytree(ROOT / folder, lab / folder)
    out = lab / "processed"
    argv = ["demo", str(lab / "raw"), "--processed", str(out), "--simulator", "standin"]
    assert cli.main([*argv, "--workers", "1"]) == 0
    return out


def test_every_variable_of_every_product_has_units_and_long_name(processed):
    missing = []
    for product in PRODUCTS:
        # as stored: a time variable's CF units are an attribute of the file
        with xr.open_dataset(processed / product, decode_times=False) as ds:
            for name, da in ds.variables.items():
                if not str(da.attrs.get("long_name", "")).strip():
                    missing.append(f"{product}: {name} has no long_name")
                # text (keys, folders, formulas, labels) has no unit; numbers all have one
                if not _is_text(da) and not str(da.attrs.get("units", "")).strip():
                    missing.append(f"{product}: {name} has no units")
    assert not missing, "\n".join(missing)
    with xr.open_dataset(processed / "calibration.nc") as cal:
        assert cal["coef"].attrs["long_name"]
        for name in ("period", "t_stall", "ced"):
            assert cal[f"{name}_model"].attrs["long_name"]
            assert (
                cal[f"{name}_fit_coef"].attrs["units"] == cal[f"{name}_fit_coef_se"].attrs["units"]
            )
        assert "b [s/kPa]" in cal["period_fit_coef"].attrs["units"]
        assert np.isfinite(cal["study_period"]).all()  # the study's values, from labdata/
