"""The report page: sections present for whatever stages exist, numbers in the
tables equal the datasets', figures embedded, nothing external."""

from __future__ import annotations

import base64
import re
from html.parser import HTMLParser

import matplotlib.pyplot as plt
import numpy as np
import pytest

from _report_data import experiments, trendlines
from sandcal import report
from sandcal.cli import main

SECTION_IDS = [
    "summary",
    "trendlines",
    "r2",
    "baselines",
    "table4",
    "mappings",
    "model-vs-experiment",
    "simulations",
    "model",
    "provenance",
]


class _Collect(HTMLParser):
    """Collects tags with their attributes, and the text of each section."""

    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.section_text: dict[str, list[str]] = {}
        self._section = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "section":
            self._section = a.get("id")
            self.section_text[self._section] = []

    def handle_endtag(self, tag):
        if tag == "section":
            self._section = None

    def handle_data(self, data):
        if self._section:
            self.section_text[self._section].append(data)


def parse(page: str) -> _Collect:
    p = _Collect()
    p.feed(page)
    return p


def text_of(page: str, section: str) -> str:
    return " ".join(" ".join(parse(page).section_text[section]).split())


def build(**kw):
    kw.setdefault("versions", {"sandcal": "0.1.0", "python": "3.11"})
    kw.setdefault("created", "2026-12-13T00:00:00+00:00")
    return report.build_report(**kw)


def test_empty_page_has_every_section_and_names_the_missing_stages():
    page = build()
    found = [a.get("id") for t, a in parse(page).tags if t == "section"]
    assert found == SECTION_IDS
    assert "sandcal ingest raw/" in text_of(page, "summary")
    assert "sandcal fit" in text_of(page, "r2")
    assert "Calibration has not been run yet" in text_of(page, "mappings")
    assert "sandcal calibrate" in text_of(page, "simulations")


def test_summary_counts_equal_the_dataset():
    ex = experiments()
    page = build(experiments=ex)
    txt = text_of(page, "summary")
    n_read = int(ex["rpm"].notnull().sum())
    assert f"{n_read} of {ex['rpm'].size} cells" in txt
    assert f"readings of 0 rpm (stalled) {int((ex['rpm'] == 0).sum())}" in txt
    # the one OL reading makes exactly one step short of repeats
    n_steps = int(ex["rpm"].notnull().any("repeat").sum())
    assert f"readings (repeats) 4 readings: 1, 5 readings: {n_steps - 1}" in txt
    # one row per session, with its date, temperature and folder
    assert "2020-01-13 24 25 0–10" in txt
    assert "mc2_r2" in txt
    # before fit has run, the fit sections say so and calibration is missing too
    assert "No trendlines yet" in text_of(page, "trendlines")
    assert "Calibration has not been run yet" in text_of(page, "model-vs-experiment")


def test_r2_table_flags_exactly_the_lines_below_the_threshold():
    tr = trendlines(r2_low=(0.0, 5.0, 2))
    page = build(trendlines=tr)
    bad = re.findall(r'<td class="bad">([0-9.]+)</td>', page)
    assert bad == ["0.800"]
    assert int((tr["r2"] < report.DEFAULT_R2_MIN).sum()) == 1
    txt = text_of(page, "r2")
    assert "1 line(s) below R² = 0.915" in txt
    # a threshold stored by fit is the one used
    tr.attrs["r2_min"] = 0.99
    page = build(trendlines=tr)
    n_below = int((tr["r2"] < 0.99).sum())
    assert len(re.findall(r'<td class="bad">', page)) == n_below == 11
    assert f"{n_below} line(s) below R² = 0.99" in text_of(page, "r2")


def test_trendline_table_lists_every_fitted_line_with_its_numbers():
    tr = trendlines()
    page = build(trendlines=tr)
    txt = text_of(page, "trendlines")
    n_lines = int(tr["slope"].notnull().sum())
    assert n_lines == 11
    # header + one row per fitted line
    chunk = page.split('id="trendlines"')[1].split("</section>")[0]
    assert chunk.count("<tr>") == 1 + n_lines
    a, b = (
        float(tr["intercept"].sel(moisture=0, mass=5, run=2)),
        float(tr["slope"].sel(moisture=0, mass=5, run=2)),
    )
    assert f"0 5 2 {report.fmt(b)} {report.fmt(a)} 0.980" in txt


def test_figure_is_embedded_as_png_of_the_drawn_size():
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [0, 1])
    page = build(
        experiments=experiments(),
        figures={"trendlines": [(fig, "a line")]},
        trendlines=trendlines(),
    )
    plt.close(fig)
    srcs = [a["src"] for t, a in parse(page).tags if t == "img"]
    assert len(srcs) == 1
    png = base64.b64decode(srcs[0].removeprefix("data:image/png;base64,"))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width = int.from_bytes(png[16:20], "big")
    height = int.from_bytes(png[20:24], "big")
    # bbox_inches="tight" trims the margins: at most the full 4x3 in at 96 dpi
    assert 0.5 * 384 < width <= 384 and 0.5 * 288 < height <= 288


def test_page_references_nothing_outside_itself():
    fig, ax = plt.subplots()
    ax.plot([1, 2])
    page = build(
        experiments=experiments(),
        trendlines=trendlines(),
        figures={"trendlines": [(fig, "x")], "baselines": [(b"\x89PNG fake", "y")]},
    )
    plt.close(fig)
    for tag, attrs in parse(page).tags:
        for key in ("src", "href"):
            if key in attrs:
                v = attrs[key]
                assert v.startswith("data:") or v.startswith("#"), (tag, v[:40])
        assert tag not in ("link", "script", "iframe", "object")
    assert "default-src 'none'" in page


def test_text_from_the_data_is_escaped():
    ex = experiments()
    folders = ex["source_folder"].values.astype(object)
    folders[0, 0] = "<b>evil & co</b>"
    ex["source_folder"] = (("moisture", "run"), folders)
    page = build(experiments=ex)
    assert "&lt;b&gt;evil &amp; co&lt;/b&gt;" in page
    assert "<b>evil" not in page


def test_provenance_lists_input_checksums_source_files_and_versions():
    page = build(
        experiments=experiments(),
        inputs={"experiments.nc": "0" * 64},
        versions={"sandcal": "9.9", "lammps": "2025.7.22.4"},
    )
    txt = text_of(page, "provenance")
    assert "experiments.nc " + "0" * 64 in txt
    assert "mc0_r1/session.toml " + "ab" * 32 in txt
    assert "lammps 2025.7.22.4" in txt
    assert "command sandcal ingest raw/" in txt


@pytest.mark.parametrize(
    "value, text",
    [
        (np.nan, "–"),
        (3, "3"),
        (3.0, "3"),
        (0.91549, "0.915"),
        (123.456, "123"),
        (1.5e-7, "1.50e-07"),
        (np.float32(2.5), "2.50"),
        (True, "yes"),
    ],
)
def test_fmt(value, text):
    assert report.fmt(value) == text


def test_environment_versions_names_the_installed_packages():
    v = report.environment_versions()
    import numpy

    assert v["numpy"] == numpy.__version__
    assert v["sandcal"] == __import__("sandcal").__version__
    assert "lammps" in v


# --- the command ------------------------------------------------------------


def test_command_writes_the_page_from_what_exists(tmp_path, capsys):
    experiments().to_netcdf(tmp_path / "experiments.nc")
    assert main(["report", "--processed", str(tmp_path)]) == 0
    page = (tmp_path / "report" / "index.html").read_text()
    out = capsys.readouterr().out
    assert "not yet made: trendlines, calibration" in out
    from sandcal.io.checksum import sha256_file

    assert sha256_file(tmp_path / "experiments.nc") in page
    assert "No trendlines yet" in text_of(page, "r2")


def test_command_on_a_missing_folder_exits_2(tmp_path, capsys):
    assert main(["report", "--processed", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert "nope: processed folder does not exist" in err
    assert "Traceback" not in err


def test_command_on_a_broken_file_exits_2_and_keeps_the_old_page(tmp_path, capsys):
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "index.html").write_text("old page")
    (tmp_path / "trendlines.nc").write_text("not netcdf")
    assert main(["report", "--processed", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "trendlines.nc: not a netCDF trendlines file" in err
    assert "Traceback" not in err
    assert (tmp_path / "report" / "index.html").read_text() == "old page"


def test_command_on_a_foreign_netcdf_exits_2(tmp_path, capsys):
    import xarray as xr

    xr.Dataset({"t": ("x", [1.0, 2.0])}).to_netcdf(tmp_path / "calibration.nc")
    assert main(["report", "--processed", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "calibration.nc: not a sandcal calibration file" in err
    assert not (tmp_path / "report" / "index.html").exists()


# --- with the real fit stage -------------------------------------------------


@pytest.fixture(scope="module")
def fitted():
    from sandcal.fit import fit_trendlines

    ex = experiments()
    return ex, fit_trendlines(ex)


def test_table4_is_the_fits_rpm_at_the_pressure(fitted):
    from sandcal.fit import rpm_at

    ex, tr = fitted
    page = build(experiments=ex, trendlines=tr, table4_pressure=650)
    tab = rpm_at(tr, 650)
    txt = text_of(page, "table4")
    assert "rpm at 650 kPa" in page
    for mass in tab["mass"].values:
        vals = " ".join(
            report.fmt(round(float(v))) for v in tab["pooled_rpm"].sel(mass=mass).values
        )
        assert f"{report.fmt(float(mass))} {vals}" in txt


def test_baselines_list_each_sessions_initial_state_and_the_spread(fitted):
    ex, tr = fitted
    page = build(trendlines=tr)
    txt = text_of(page, "baselines")
    a = float(tr["baseline_intercept"].sel(moisture=2.0, run=2))
    se = float(tr["baseline_intercept_se"].sel(moisture=2.0, run=2))
    assert f"2 2 2020-01-15 {report.fmt(a)} ± {report.fmt(se, 2)}" in txt
    top = float(tr["baseline_range_rpm"].sel(pressure=700.0))
    assert f"{report.fmt(top)} rpm (largest − smallest) at 700 kPa" in txt
    # the 700 kPa column holds each run's initial-state line at 700 kPa
    b = a + 700 * float(tr["baseline_slope"].sel(moisture=2.0, run=2))
    assert report.fmt(b) in txt


@pytest.mark.slow
def test_make_figures_draws_the_fit_figures(fitted):
    ex, tr = fitted
    open_before = set(plt.get_fignums())  # other tests may leave figures open
    figs = report.make_figures(ex, tr, None)
    n_moist = tr.sizes["moisture"]
    assert len(figs["trendlines"]) == 2 * n_moist  # as read and corrected
    assert len(figs["baselines"]) == 1 and len(figs["table4"]) == 1
    for f in figs.values():
        for png, _ in f:
            assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(plt.get_fignums()) <= open_before  # drawn, encoded and closed
    page = build(experiments=ex, trendlines=tr, figures=figs)
    assert page.count("<img ") == 2 * n_moist + 2


@pytest.mark.slow
def test_a_broken_figure_is_left_out_not_fatal(fitted, caplog):
    ex, tr = fitted
    broken = tr.drop_vars("baseline_ref_rpm")  # plot_initial_states needs it
    figs = report.make_figures(None, broken, None)
    assert "baselines" not in figs
    assert "figure 'Initial-state" in caplog.text


def test_the_studys_table4_is_shown_beside_sandcals(fitted):
    from pathlib import Path

    from sandcal.io.labdata import read_table

    ex, tr = fitted
    df = read_table(Path(__file__).resolve().parents[2] / "labdata" / "table4_rpm_700kPa.csv")
    page = build(trendlines=tr, published_table4=df)
    txt = text_of(page, "table4")
    assert "The study's published Table 4" in txt
    row = df[(df.mass_from_kg == 11.25)].sort_values("moisture_percent")
    assert "11.25 " + " ".join(report.fmt(float(v)) for v in row.rpm) in txt
    first = df[(df.mass_from_kg == 0)].sort_values("moisture_percent")
    assert "0–5 " + " ".join(report.fmt(float(v)) for v in first.rpm) in txt
    # at another pressure the study's 700 kPa table would mislead: not shown
    assert "published" not in text_of(
        build(trendlines=tr, published_table4=df, table4_pressure=500), "table4"
    )


# --- with a calibration (the analytic stand-in, seconds) ----------------------


@pytest.fixture(scope="module")
def calibrated():
    from sandcal.calibrate import calibrate
    from sandcal.standin import StandIn, make_targets

    sim = StandIn()
    cal = calibrate(make_targets(sim, seed=1), sim)
    # what io.calibration writes: strings for the object variables
    for name in list(cal.variables):
        if cal[name].dtype == object:
            cal[name] = cal[name].astype(str)
    return cal


@pytest.mark.slow
def test_calibration_sections_show_the_mappings_and_the_differences(calibrated):
    cal = calibrated
    page = build(calibration=cal)
    maps = text_of(page, "mappings")
    for p in cal["point"].values:
        per, se = float(cal["period"].sel(point=p)), float(cal["period_se"].sel(point=p))
        assert f"{report.fmt(float(p))} {report.fmt(per)} ± {report.fmt(se, 2)}" in maps
    for m in cal["moisture"].values:
        ced, se = float(cal["ced"].sel(moisture=m)), float(cal["ced_se"].sel(moisture=m))
        assert f"{report.fmt(float(m))} {report.fmt(ced)} ± {report.fmt(se, 2)}" in maps
        # the bulk densities of this calibration are inputs (the simulator's default)
        assert "simulator default (input)" in maps
    best = __import__("json").loads(cal.attrs["best_mapping"])
    assert f"{best['period']} (best)" in maps
    assert "analytic stand-in simulator" in maps
    mve = text_of(page, "model-vs-experiment")
    assert f"RMS {report.fmt(float(cal.attrs['rms_difference']))} rpm" in mve
    # one difference row per moisture and point, each value model - experiment
    chunk = page.split('id="model-vs-experiment"')[1].split("</section>")[0]
    n_tables = sum(
        bool(cal["experiment_rpm"].sel(moisture=m).notnull().any()) for m in cal["moisture"].values
    )
    assert chunk.count("difference [rpm]") == n_tables * cal.sizes["point"]
    d = float(cal["difference"].sel(moisture=0.0, mass=10.0, point=400.0))
    assert report.fmt(round(d, 1) + 0.0) in mve
    # every simulation is listed
    sims = page.split('id="simulations"')[1].split("</section>")[0]
    assert sims.count("<tr>") == 1 + cal.sizes["sim"]
    assert f"{cal.sizes['sim']} simulations used" in text_of(page, "simulations")
    # before the calibration, the same sections say it is missing
    assert "Calibration has not been run yet" in text_of(build(), "model-vs-experiment")


@pytest.mark.slow
def test_a_calibrated_bulk_density_is_shown_with_its_error_and_prior(calibrated):
    cal = calibrated.copy(deep=True)
    cal["bulk_density"][:] = [1550.0, 1234.0, 1180.0]
    cal["bulk_density_se"][:] = [0.0, 56.0, 61.0]
    cal["bulk_density_prior"][:] = [1550.0, 1318.0, 1290.0]
    cal["bulk_density_calibrated"][:] = [0, 1, 1]
    maps = text_of(build(calibration=cal), "mappings")
    assert f"{report.fmt(1550.0)} (input)" in maps
    assert f"{report.fmt(1234.0)} ± {report.fmt(56.0, 2)} (prior {report.fmt(1318.0)})" in maps


@pytest.mark.slow
def test_a_failed_simulation_is_highlighted(calibrated):
    cal = calibrated.copy(deep=True)
    status = cal["sim_status"].values.astype(object)
    status[3] = "failed"
    cal["sim_status"] = ("sim", status.astype(str))
    page = build(calibration=cal)
    sims = page.split('id="simulations"')[1].split("</section>")[0]
    rows = sims.split("<tr>")[2:]
    assert '<td class="bad">failed</td>' in rows[3]
    assert sum('class="bad"' in r for r in rows) == 1
    assert "1 failed" in text_of(page, "simulations")


@pytest.mark.slow
def test_parameters_at_the_search_bound_are_named(calibrated):
    cal = calibrated.copy()
    cal.attrs["at_search_bound"] = '["ced 4 %"]'
    txt = text_of(build(calibration=cal), "mappings")
    assert "At the bound of the search, so without a standard error: ced 4 %." in txt
    assert "At the bound" not in text_of(build(calibration=calibrated), "mappings")


def test_a_reconstructed_campaign_is_labelled_as_such():
    ex = experiments()
    assert "Reconstructed campaign, not measured data" not in build(experiments=ex)
    ex["operator"] = (("moisture", "run"), np.full((2, 2), "unknown (reconstructed)"))
    assert report.is_reconstructed(ex)
    assert "Reconstructed campaign, not measured data" in text_of(build(experiments=ex), "summary")
