"""A contact law per moisture: ``SimParams.sand``, the ``--sand-contact`` table,
the routing simulator, and the calibration that gives each moisture's runs
their own settings."""

import json
import subprocess
import sys

import pytest

from sandcal import pipeline
from sandcal.calibrate import Settings
from sandcal.calibrate.calibration import search
from sandcal.calibrate.runner import make_params, run_key
from sandcal.contact import SandVariants, sand_config
from sandcal.errors import InputError
from sandcal.io.labdata import read_sand_contact
from sandcal.seam import SimParams, SimResult, sand_overrides
from sandcal.standin import StandIn, make_targets

PAIR = (("rolling_friction", 0.02), ("wall_friction", 0.2))


# --- SimParams.sand ---------------------------------------------------------------


def test_plain_runs_keep_their_cache_keys():
    """A run without its own settings has the dict (and so the key) it always had."""
    p = SimParams(10.0, 0.0, 0.19, 2.6, 1, 1.0, 1550.0)
    d = p.as_dict()
    assert "sand" not in d
    assert set(d) == {"mass", "ced", "period", "t_stall", "seed", "dt_scale", "bulk_density"}
    q = SimParams(10.0, 0.0, 0.19, 2.6, 1, 1.0, 1550.0, sand=PAIR)
    assert q.as_dict()["sand"] == [["rolling_friction", 0.02], ["wall_friction", 0.2]]
    assert run_key(p, {"x": 1}) != run_key(q, {"x": 1})


def test_sand_is_normalized_and_checked():
    # JSON brings lists back, in any order: the same params, the same key
    q = SimParams(10.0, 0.0, 0.19, 2.6, sand=[["wall_friction", 0.2], ["rolling_friction", 0.02]])
    assert q.sand == PAIR
    assert SimParams(**q.as_dict()) == q
    assert sand_overrides({"wall_friction": 1}) == (("wall_friction", 1.0),)
    with pytest.raises(ValueError, match="not a sand contact setting"):
        SimParams(10.0, 0.0, 0.19, 2.6, sand=(("youngs_modulus", 1e7),))
    with pytest.raises(ValueError, match=">= 0"):
        sand_overrides({"friction": -0.1})


def test_no_sand_runs_have_no_contact_settings():
    """The no-sand runs are shared by every moisture: they carry none."""
    assert make_params(0.0, 0.0, 0.19, 2.6, sand=PAIR).sand == ()
    assert make_params(7.5, 0.0, 0.19, 2.6, sand=PAIR).sand == PAIR


# --- the table --------------------------------------------------------------------


def write(tmp_path, text, name="contact.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_sand_contact(tmp_path):
    path = write(
        tmp_path,
        "# moist sand rolls freely and slides on the paddle\n"
        "moisture_percent,rolling_friction,wall_friction\n"
        "2,0.02,0.2\n"
        "4,0.05,\n",
    )
    assert read_sand_contact(path) == {
        2.0: {"rolling_friction": 0.02, "wall_friction": 0.2},
        4.0: {"rolling_friction": 0.05},  # a blank cell keeps the model's
    }


@pytest.mark.parametrize(
    "text, message, line, value",
    [
        ("moisture_percent,youngs_modulus\n2,1e7\n", "not a sand contact setting", None, "youngs"),
        ("moisture\n2\n", "needs the column moisture_percent", None, None),
        ("moisture_percent,rolling_friction\n2,0.02\n4,-0.1\n", ">= 0", 3, "-0.1"),
        ("moisture_percent,rolling_friction\n2,0.02\n2,0.03\n", "given twice", 3, "2"),
        ("moisture_percent,wall_friction\n2,abc\n", "not a number", 2, "abc"),
        ("moisture_percent,wall_friction\n2,inf\n", "finite", 2, "inf"),
    ],
)
def test_bad_sand_contact_tables_name_the_file_line_and_value(tmp_path, text, message, line, value):
    path = write(tmp_path, text)
    with pytest.raises(InputError) as err:
        read_sand_contact(path)
    assert message in err.value.message
    assert err.value.file == str(path)
    if line is not None:
        assert err.value.line == line
    if value is not None:
        assert value in str(err.value.value)


# --- the routing simulator --------------------------------------------------------


class Fake:
    """A simulator that says which settings ran each call."""

    def __init__(self, sand=None):
        self.sand = dict(sand or {})
        self.calls = []
        self.preset = "fake"

    def identity(self):
        return {"simulator": "fake"}

    def __call__(self, params):
        self.calls.append(params)
        return SimResult(status="ok", rpm=100.0 + 100 * self.sand.get("rolling_friction", 0.0))

    def run_stages(self, params):
        return [self(p) for p in params]

    def estimate_cost(self, params):
        return 1.0 + len(self.sand)

    def has_state(self, state):
        return state == "known"


def test_sand_variants_route_each_run_to_its_own_settings():
    made = []

    def make(sand):
        made.append(sand)
        return Fake(sand)

    base = Fake()
    sim = SandVariants(base, make)
    plain = SimParams(10.0, 0.0, 0.19, 2.6)
    moist = SimParams(10.0, 0.0, 0.19, 2.6, sand=PAIR)
    assert sim(plain).rpm == 100.0
    assert base.calls == [plain]  # unchanged
    assert sim(moist).rpm == pytest.approx(102.0)
    assert sim(moist).rpm == pytest.approx(102.0)
    assert made == [{"rolling_friction": 0.02, "wall_friction": 0.2}]  # made once
    variant = sim.variant(PAIR)
    assert variant.calls == [plain, plain]  # its settings are its own; the params are plain
    assert sim.estimate_cost(moist) == 3.0 and sim.estimate_cost(plain) == 1.0
    # everything else is the base's: identity (the cache key holds SimParams.sand), preset, states
    assert sim.identity() == base.identity()
    assert sim.preset == "fake"
    assert sim.has_state("known") and not sim.has_state("other")
    assert [r.rpm for r in sim.run_stages([moist, moist])] == pytest.approx([102.0, 102.0])
    with pytest.raises(ValueError, match="differ in their sand settings"):
        sim.run_stages([plain, moist])


def test_sand_config_puts_the_overrides_over_the_model_config():
    config = {"sand": {"friction": 0.45}, "steady": {"t_max": 4.5}}
    out = sand_config(config, {"rolling_friction": 0.02})
    assert out == {"sand": {"friction": 0.45, "rolling_friction": 0.02}, "steady": {"t_max": 4.5}}
    assert config == {"sand": {"friction": 0.45}, "steady": {"t_max": 4.5}}  # unchanged


def test_the_lammps_simulator_runs_a_variant_with_the_runs_frictions(tmp_path):
    """Through :func:`pipeline.simulator`: a run with its own settings gets a
    model whose deck has them, in the same work folders, with its own beds."""
    sim = pipeline.simulator("dem", tmp_path, preset="smoke")
    assert isinstance(sim, SandVariants)
    plain = SimParams(10.0, 0.0, 0.19, 2.6, bulk_density=1550.0)
    variant = sim.variant(PAIR)
    assert variant.workdir == sim.base.workdir and variant.bed_cache == sim.base.bed_cache
    v_base, v_var = sim.base.run_values(plain), variant.run_values(plain)
    assert (v_var["mu_roll"], v_var["mu_pw"]) == (0.02, 0.2)
    assert (v_base["mu_roll"], v_base["mu_pw"]) == (
        sim.base.cfg["sand"]["rolling_friction"],
        sim.base.cfg["sand"]["wall_friction"],
    )
    assert v_base["mu_roll"] != 0.02
    # the sliding friction between grains is the model's in both
    assert v_var["mu_pp"] == v_base["mu_pp"]
    assert variant._bed_path(plain) != sim.base._bed_path(plain)
    assert sim.identity() == sim.base.identity()


# --- the calibration --------------------------------------------------------------


def test_calibration_gives_each_moistures_runs_their_own_settings():
    """Every run with sand at 2 % carries the table's settings; the dry and
    no-sand runs carry none (the stand-in does not model contact, so the
    answer is the plain one, without its noise, which its inputs seed)."""
    sim = StandIn(noise_rpm=0.0)
    targets = make_targets(StandIn(), seed=3)
    bulk = {0.0: 1550.0, 2.0: 1318.0, 4.0: 1290.0}
    pair = {2.0: {"rolling_friction": 0.02, "wall_friction": 0.2}}
    st, _ = search(targets, sim, settings=Settings(bulk_density=bulk, sand_contact=pair))
    ref, _ = search(targets, StandIn(noise_rpm=0.0), settings=Settings(bulk_density=bulk))
    seen = {}
    for rec in st.runner.records.values():
        for mo, m, _p in rec.tags:
            want = PAIR if (mo == 2.0 and m > 0) else ()
            assert rec.params.sand == want, (mo, m, rec.params)
            seen[want] = seen.get(want, 0) + 1
    assert seen[PAIR] > 0 and seen[()] > 0
    assert st.theta.ced == pytest.approx(ref.theta.ced)
    assert st.settings.sand_for(2.0) == PAIR and st.settings.sand_for(4.0) == ()


def test_cli_sand_contact_errors(tmp_path):
    """A bad table, or a table with the stand-in: exit 2, the file named, no traceback."""
    bad = write(tmp_path, "moisture_percent,rolling_friction\n2,-1\n", "bad.csv")
    good = write(tmp_path, "moisture_percent,rolling_friction\n2,0.02\n", "good.csv")
    base = [sys.executable, "-m", "sandcal", "calibrate", "--processed", str(tmp_path)]
    for extra, words in (
        (["--sand-contact", str(good), "--simulator", "standin"], "needs --simulator dem"),
        (["--sand-contact", str(bad), "--dry-run"], "bad.csv"),
    ):
        out = subprocess.run(base + extra, capture_output=True, text=True)
        assert out.returncode == 2, out.stderr
        assert words in out.stderr
        assert "Traceback" not in out.stderr


def test_summary_names_the_contact_law_per_moisture():
    import xarray as xr

    from sandcal.calibrate.summary import contact_notes

    settings = {"sand_contact": {"2.0": {"rolling_friction": 0.02, "wall_friction": 0.2}}}
    ds = xr.Dataset(attrs={"settings": json.dumps(settings)})
    (line,) = contact_notes(ds)
    assert "2 %: rolling_friction 0.02, wall_friction 0.2" in line
    assert contact_notes(xr.Dataset(attrs={"settings": "{}"})) == []


def test_a_single_run_from_a_calibration_takes_its_contact_law(tmp_path, monkeypatch):
    """``sandcal simulate`` at a moisture the calibration gave its own contact
    law runs with it; other moistures, and the empty drum, with the model's."""
    import sandcal.dem
    from sandcal.calibrate import calibrate
    from sandcal.io.calibration import write_calibration
    from sandcal.single import conditions, simulate_one

    sim = StandIn()
    pair = {2.0: {"rolling_friction": 0.02, "wall_friction": 0.2}}
    settings = Settings(bulk_density={0.0: 1550.0, 2.0: 1318.0, 4.0: 1290.0}, sand_contact=pair)
    path = tmp_path / "calibration.nc"
    write_calibration(calibrate(make_targets(sim, seed=2), sim, settings=settings), path)

    def at(moisture, mass):
        return conditions(moisture=moisture, mass=mass, pressure=400.0, calibration=path)

    c = at(2.0, 10.0)
    assert c.sand == PAIR
    assert "rolling_friction 0.02, wall_friction 0.2" in c.sources["sand"]
    assert at(4.0, 10.0).sand == () and at(2.0, 0.0).sand == ()
    assert c.params().sand == ()  # the settings go into the model, not the params

    seen = {}

    class Capture:
        def __init__(self, preset, config, workdir, mpi_ranks):
            seen["config"] = config

        def __call__(self, params):
            seen["params"] = params
            return SimResult(status="ok", rpm=1.0)

    monkeypatch.setattr(sandcal.dem, "Simulator", Capture)
    simulate_one(c, tmp_path / "out", preset="smoke", dump_every=0)
    assert seen["config"]["sand"] == {"rolling_friction": 0.02, "wall_friction": 0.2}
    assert seen["params"].sand == ()
