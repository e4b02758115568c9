"""The shared plumbing: error formatting, atomic replacement, CLI exit codes."""

import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from sandcal import cli
from sandcal.errors import InputError
from sandcal.io.atomic import atomic_path, write_netcdf_atomic, write_text_atomic
from sandcal.schema import EXPERIMENTS, annotate, check


def test_input_error_names_file_line_and_value():
    err = InputError("pressure is negative", file="raw/s1/regulator.csv", line=7, value="-50")
    assert str(err) == "raw/s1/regulator.csv:7: pressure is negative ('-50')"
    assert err.exit_code == 2


def test_atomic_write_keeps_old_file_when_writer_fails(tmp_path):
    dest = tmp_path / "out.txt"
    write_text_atomic(dest, "old")
    with pytest.raises(RuntimeError), atomic_path(dest) as tmp:
        tmp.write_text("half-written")
        raise RuntimeError("boom")
    assert dest.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temp file left


def test_atomic_netcdf_roundtrip(tmp_path):
    ds = xr.Dataset({"x": ("a", np.arange(3.0))}, coords={"a": [1, 2, 3]})
    write_netcdf_atomic(ds, tmp_path / "d.nc")
    with xr.open_dataset(tmp_path / "d.nc") as back:
        xr.testing.assert_identical(back.load(), ds)


def test_netcdf_writes_from_many_threads_at_once_all_succeed(tmp_path):
    # two DEM runs of a calibration (threads) that finish together write their
    # series at the same moment; HDF5 is not thread-safe without the lock
    import threading
    from concurrent.futures import ThreadPoolExecutor

    ds = xr.Dataset({"rpm": (("time",), np.arange(20000.0))}, coords={"time": np.arange(20000)})
    barrier = threading.Barrier(8)

    def write(k):
        barrier.wait()
        return write_netcdf_atomic(ds.assign_attrs(k=k), tmp_path / f"run{k}" / "series.nc")

    with ThreadPoolExecutor(8) as ex:
        paths = list(ex.map(write, range(8)))
    for k, path in enumerate(paths):
        with xr.open_dataset(path) as back:
            assert back.attrs["k"] == k
            np.testing.assert_array_equal(back["rpm"].values, ds["rpm"].values)


def test_schema_check_reports_missing_and_wrong_dims():
    ds = xr.Dataset({"rpm": (("moisture", "mass"), np.zeros((1, 1)))})
    with pytest.raises(InputError, match="rpm.*dims"):
        check(ds, {"rpm": EXPERIMENTS["rpm"]}, source="x.nc")
    with pytest.raises(InputError, match="missing variable 'pressure_error'"):
        check(ds, {"pressure_error": EXPERIMENTS["pressure_error"]}, source="x.nc")


def test_annotate_sets_units_and_long_name():
    ds = xr.Dataset({"rpm": ("pressure", [1.0])}, coords={"pressure": [300.0]})
    annotate(ds, EXPERIMENTS)
    assert ds["rpm"].attrs["units"] == "1/min"
    assert ds["pressure"].attrs["units"] == "kPa"
    assert "long_name" in ds["pressure"].attrs


def test_cli_without_command_is_usage_error(capsys):
    assert cli.main([]) == 2


def test_cli_unknown_option_exits_2():
    proc = subprocess.run(
        [sys.executable, "-m", "sandcal", "--no-such-option"], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
