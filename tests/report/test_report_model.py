"""The report's model section: the calibrated run per moisture at the middle
point, its snapshot and its rpm against time with the steady window."""

from __future__ import annotations

import base64
import io
import re

import pytest

from _model_runs_data import RULE, make_processed, series
from sandcal.io.calibration import open_calibration
from sandcal.io.model_runs import find_model_runs, middle_point
from sandcal.plot.model import plot_run_rpm, steady_window


def test_steady_window_is_the_last_2w_batches():
    ds = series(120.0)
    t_discard, a, b = steady_window(ds)
    assert t_discard == RULE.t_discard
    # 600 samples of 2 ms: batches of 0.04 s from t = 0.2 to 1.2 -> 25 batches
    assert b == pytest.approx(1.2)
    assert a == pytest.approx(1.2 - 2 * RULE.window * RULE.batch)
    ax = plot_run_rpm(ds, title="x")
    xs = sorted((p.get_x(), p.get_x() + p.get_width()) for p in ax.patches)
    assert xs[0] == pytest.approx((0.0, RULE.t_discard))
    assert xs[-1] == pytest.approx((a, b))
    assert "rpm" in ax.get_legend().get_texts()[-1].get_text()
    assert ax.get_xlabel() == "simulated time [s]"


def test_find_model_runs_takes_the_middle_mass_with_both_files(tmp_path):
    processed = make_processed(tmp_path, without_snapshot={2.0}, without_entry={4.0})
    cal = open_calibration(processed / "calibration.nc")
    assert middle_point(cal) == 400.0
    runs = {r.moisture: r for r in find_model_runs(cal, processed)}
    assert sorted(runs) == [0.0, 2.0, 4.0]
    r0 = runs[0.0]
    masses = sorted(
        float(k)
        for k in cal["mass"].values
        if k > 0 and str(cal["model_sim_key"].sel(moisture=0.0, mass=k, point=400.0).values)
    )
    assert r0.mass == masses[(len(masses) - 1) // 2]
    assert r0.snapshot[:2] == b"\xff\xd8" and r0.series is not None and not r0.note
    assert runs[2.0].series is not None and runs[2.0].snapshot is None
    assert "numerics.image_final" in runs[2.0].note
    assert runs[4.0].series is None and "no cached result" in runs[4.0].note


def _images(page: str) -> dict[str, tuple[str, bytes]]:
    """alt text -> (mime type, bytes) of every embedded image."""
    out = {}
    for mime, data, alt in re.findall(
        r'<img src="data:(image/\w+);base64,([A-Za-z0-9+/=]+)" alt="([^"]*)"', page
    ):
        out[alt] = (mime, base64.b64decode(data))
    return out


def test_report_shows_snapshot_and_rpm_figure_per_moisture(tmp_path):
    from PIL import Image

    from sandcal import pipeline

    processed = make_processed(tmp_path, without_snapshot={4.0})
    out = pipeline.report(processed, labdata=None)
    page = out.path.read_text()
    assert '<section id="model">' in page
    model = page.split('<section id="model">', 1)[1].split("</section>", 1)[0]
    imgs = _images(model)
    snaps = {a: v for a, v in imgs.items() if "the bed and the paddle" in a}
    rpms = {a: v for a, v in imgs.items() if "shaft speed against time" in a}
    assert len(snaps) == 2 and len(rpms) == 3
    for alt, (mime, data) in {**snaps, **rpms}.items():
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            assert im.format == ("JPEG" if mime == "image/jpeg" else "PNG"), alt
            assert im.size[0] > 100 and im.size[1] > 50
    assert all(m == "image/jpeg" for m, _ in snaps.values())
    assert "400 kPa" in next(iter(snaps))
    assert "numerics.image_final" in model  # the moisture without a snapshot says why


def test_standin_calibration_has_no_run_folders(tmp_path):
    from sandcal.calibrate import RunCache, calibrate
    from sandcal.io.calibration import write_calibration
    from sandcal.standin import StandIn, make_targets

    processed = tmp_path / "processed"
    sim = StandIn()
    cal = calibrate(make_targets(sim, seed=2), sim, cache=RunCache(processed / "cache" / "runs"))
    write_calibration(cal, processed / "calibration.nc")
    runs = find_model_runs(open_calibration(processed / "calibration.nc"), processed)
    assert len(runs) == 3
    assert all(r.series is None and r.snapshot is None for r in runs)
    assert all("no run folder" in r.note for r in runs)
