"""The report renders in a real browser (headless Chromium) and every figure decodes.

Chromium is Debian's ``chromium`` package (``make browser`` installs it). The
test starts it itself; without it the test is skipped with the reason.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import matplotlib.pyplot as plt
import pytest

from _report_data import experiments, trendlines
from sandcal import report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium not installed (make browser installs Debian's package)"
)

# Writes, once the page has loaded, what the browser made of every image.
_PROBE = """<script>
window.addEventListener('load', () => {
  const out = document.createElement('pre');
  out.id = 'probe';
  out.textContent = JSON.stringify([...document.images].map(
      i => ({complete: i.complete, w: i.naturalWidth, h: i.naturalHeight, alt: i.alt})));
  document.body.appendChild(out);
});
</script>"""


def chromium(args: list[str], tmp_path, timeout: float = 90) -> subprocess.CompletedProcess:
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        "--disable-dev-shm-usage",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def probe_images(page: str, tmp_path) -> tuple[list[dict], str]:
    """Load *page* in Chromium; return the per-image probe and the final DOM.

    The page's Content-Security-Policy is kept as it is (``img-src data:``, so an
    external image would fail to decode) except that the inline probe script
    is allowed to run.
    """
    assert "script-src" not in page
    probed = page.replace("default-src 'none';", "default-src 'none'; script-src 'unsafe-inline';")
    probed = probed.replace("</body>", _PROBE + "</body>")
    path = tmp_path / "probed.html"
    path.write_text(probed)
    res = chromium(["--virtual-time-budget=10000", "--dump-dom", path.as_uri()], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    m = re.search(r'<pre id="probe">(.*?)</pre>', res.stdout, re.S)
    assert m, "the page did not finish loading: " + res.stdout[-500:]
    return json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&")), res.stdout


def _figures(n: int):
    figs = []
    for i in range(n):
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.plot([0, 700], [0, 100 * (i + 1)], label=f"line {i}")
        ax.set_xlabel("pressure [kPa]")
        ax.legend()
        figs.append((fig, f"figure {i}"))
    return figs


def test_report_loads_in_chromium_and_every_figure_decodes(tmp_path):
    figs = _figures(3)
    page = report.build_report(
        experiments(),
        trendlines(),
        None,
        figures={"trendlines": figs[:2], "baselines": figs[2:]},
    )
    for f, _ in figs:
        plt.close(f)
    images, dom = probe_images(page, tmp_path)
    assert [i["alt"] for i in images] == ["figure 0", "figure 1", "figure 2"]
    for img in images:
        assert img["complete"] and img["w"] > 100 and img["h"] > 50, img
    # the sections made it into the rendered DOM
    for sid in ("summary", "r2", "provenance"):
        assert f'id="{sid}"' in dom
    assert "Calibration has not been run yet" in dom


def test_an_external_image_is_blocked_so_a_passing_page_is_self_contained(tmp_path):
    page = report.build_report(experiments())
    page = page.replace("</main>", '<img src="https://example.org/x.png" alt="ext"></main>')
    images, _ = probe_images(page, tmp_path)
    assert images == [{"complete": True, "w": 0, "h": 0, "alt": "ext"}]


def test_screenshot_of_the_page(tmp_path):
    page = report.build_report(experiments(), trendlines(), None, figures={})
    path = tmp_path / "index.html"
    path.write_text(page)
    png = tmp_path / "shot.png"
    res = chromium(
        [
            f"--screenshot={png}",
            "--window-size=1400,3000",
            "--virtual-time-budget=5000",
            path.as_uri(),
        ],
        tmp_path,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert int.from_bytes(data[16:20], "big") == 1400


@pytest.fixture(scope="module")
def bundled_processed(tmp_path_factory):
    """The whole pipeline on the bundled campaign, calibrated with the stand-in."""
    from pathlib import Path

    from sandcal.cli import main

    root = Path(__file__).resolve().parents[2]
    out = tmp_path_factory.mktemp("processed")
    for argv in (
        ["ingest", str(root / "raw"), "--processed", str(out)],
        ["fit", "--processed", str(out), "--no-figures"],
        ["calibrate", "--processed", str(out), "--simulator", "standin", "--no-figures"],
        ["report", "--processed", str(out)],
    ):
        assert main(argv) == 0, argv
    return out


@pytest.mark.slow
def test_full_report_of_the_bundled_campaign_renders_every_figure(bundled_processed, tmp_path):
    import xarray as xr

    page = (bundled_processed / "report" / "index.html").read_text()
    images, dom = probe_images(page, tmp_path)
    with xr.open_dataset(bundled_processed / "trendlines.nc") as tr:
        n_moist = tr.sizes["moisture"]
    with xr.open_dataset(bundled_processed / "calibration.nc") as cal:
        n_cal_moist = cal.sizes["moisture"]
        n_sims = cal.sizes["sim"]
    # trendlines as read and corrected per moisture, initial states, rpm vs
    # moisture, period and CED mappings, model vs experiment per moisture
    assert len(images) == 2 * n_moist + 2 + 2 + n_cal_moist
    for img in images:
        assert img["complete"] and img["w"] > 200 and img["h"] > 150, img
    assert "analytic stand-in simulator" in dom
    assert "Reconstructed campaign, not measured data" in dom
    assert f"{n_sims} simulations used" in dom
    # a look at it: the screenshot is kept next to the page for a person to open
    shot = bundled_processed / "report" / "screenshot.png"
    res = chromium(
        [
            f"--screenshot={shot}",
            "--window-size=1400,5000",
            "--virtual-time-budget=5000",
            (bundled_processed / "report" / "index.html").as_uri(),
        ],
        tmp_path,
    )
    assert res.returncode == 0 and shot.read_bytes()[:4] == b"\x89PNG"


def test_model_snapshot_and_rpm_figures_render(tmp_path):
    from _model_runs_data import make_processed
    from sandcal import pipeline

    processed = make_processed(tmp_path)
    page = pipeline.report(processed, labdata=None).path.read_text()
    images, dom = probe_images(page, tmp_path)
    snaps = [i for i in images if "the bed and the paddle" in i["alt"]]
    rpms = [i for i in images if "shaft speed against time" in i["alt"]]
    assert len(snaps) == 3 and len(rpms) == 3
    for img in snaps + rpms:
        assert img["complete"] and img["w"] > 100 and img["h"] > 50, img
    assert 'id="model"' in dom
