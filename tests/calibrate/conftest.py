"""Shared fixtures of the calibration tests."""

import pytest


@pytest.fixture
def standin_cli(tmp_path, monkeypatch):
    """``sandcal calibrate`` on the analytic stand-in with its own targets (no
    trendlines file is read): the processed folder and the argument list."""
    import xarray as xr

    import sandcal.fit
    import sandcal.io.trendlines
    from sandcal.standin import StandIn, make_targets

    processed = tmp_path / "processed"
    processed.mkdir()
    (processed / "trendlines.nc").write_bytes(b"")
    tg = make_targets(StandIn(), seed=5)
    monkeypatch.setattr(sandcal.io.trendlines, "open_trendlines", lambda path: xr.Dataset())
    monkeypatch.setattr(sandcal.fit, "calibration_targets", lambda trend, points: tg)
    return processed, ["calibrate", "--processed", str(processed), "--simulator", "standin"]
