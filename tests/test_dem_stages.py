"""The staged deck (the lab's protocol as one run) without LAMMPS: rendering,
stage plan and state ids, cutting the series into stages, MSER."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from sandcal.calibrate.runner import run_key
from sandcal.dem import Simulator
from sandcal.dem import config as cf
from sandcal.dem import result as rs
from sandcal.dem import stages as sg
from sandcal.dem.steady import mser_truncation
from sandcal.seam import SimParams

IDENTITY = {"simulator": "test"}
DRIVES = [(0.264774, 1.67892), (0.19005, 2.32073), (0.148107, 2.81277)]


def chain(**kw) -> list[SimParams]:
    return [SimParams(10.0, 0.0, a, b, bulk_density=1550.0, **kw) for a, b in DRIVES]


def rendered(tmp_path, params: list[SimParams]) -> tuple[str, list[sg.Stage], Simulator]:
    sim = Simulator("smoke", workdir=tmp_path)
    _, stages = sg.plan(params, IDENTITY, tmp_path / "runs")
    values = sim.run_values(stages[0].params)
    values["bed_file"] = "bed.restart"
    sim._write_deck(tmp_path, values, [sim._stage_values(st, tmp_path) for st in stages])
    return (tmp_path / "run.in").read_text(), stages, sim


def test_deck_holds_one_stage_block_per_drive_in_order(tmp_path):
    text, stages, sim = rendered(tmp_path, chain())
    blocks = re.findall(r"^# ==== stage (\d) of 3: period (\S+) s, T_stall (\S+) N m", text, re.M)
    assert [(int(k), float(p), float(t)) for k, p, t in blocks] == [
        (k + 1, p, t) for k, (p, t) in enumerate(DRIVES)
    ]
    assert text.count("include         stage.in") == 3
    # each stage sets its own drive before its include, in order
    for name, want in (
        ("T_stall", [t for _, t in DRIVES]),
        ("w0", [2 * math.pi / p for p, _ in DRIVES]),
    ):
        got = [float(v) for v in re.findall(rf"^variable\s+{name}\s+equal (\S+)", text, re.M)]
        assert got == pytest.approx(want, rel=1e-9)
    # the drive is not also in the header: only the stages set it
    head = text.split("# ==== stage 1", 1)[0]
    assert not re.search(r"^variable\s+(T_stall|w0|t_check|n_max)\s", head, re.M)
    # stage 1 from rest waits t_discard, the others are warm: t_discard_warm
    t_check = [float(v) for v in re.findall(r"^variable\s+t_check\s+equal (\S+)", text, re.M)]
    cold, warm = sim.rule(stages[0].params), sim.rule(stages[1].params)
    # half a step before the rule's: LAMMPS tests first at the step where the
    # 2W-th batch ends, whatever the rounding of the printed number
    half = 0.5 * cf.timestep(sim.cfg, 1.0)[0]
    want = [cold.t_check - half, warm.t_check - half, warm.t_check - half]
    assert t_check == pytest.approx(want, rel=1e-9)
    assert warm.t_discard == sim.cfg["steady"]["t_discard_warm"] < cold.t_discard
    assert warm.t_check < cold.t_check
    # each stage writes its end state into the folder its state id names
    outs = re.findall(r"^variable\s+state_out\s+string (\S+)", text, re.M)
    assert outs == [f"runs/{st.state}/end.restart.tmp" for st in stages]
    # the included stage deck: windows made and removed per stage, one run each
    stage_in = (tmp_path / "stage.in").read_text()
    assert stage_in.index("fix             win1") < stage_in.index("run             ${n_max}")
    assert stage_in.index("write_restart   ${state_out}") < stage_in.index("unfix           win1")
    assert "variable        steady equal (v_t_stage>=v_t_check)" in stage_in
    assert "halt ${batch} v_steady > 0.5 error continue" in stage_in


def test_one_stage_deck_is_a_run_from_rest(tmp_path):
    text, stages, _ = rendered(tmp_path, chain()[:1])
    assert text.count("include         stage.in") == 1
    assert "(from rest) ====" in text
    warm, _, _ = rendered(tmp_path / "w", [replace(chain()[0], start="0123456789abcdef")])
    assert "(warm: from the saved end state ${bed_file}) ====" in warm


def test_plan_chains_the_end_states_and_keys_a_single_run_as_before(tmp_path):
    params = chain()
    key, stages = sg.plan(params, IDENTITY, tmp_path)
    assert [st.params.start for st in stages] == ["", stages[0].state, stages[1].state]
    assert [st.warm for st in stages] == [False, True, True]
    # the end state of stage k is the folder (and id) of a single run of its params
    for st in stages:
        assert st.state == sg.state_id(st.params, IDENTITY)
        assert st.folder == tmp_path / st.state
        assert sg.valid_id(st.state)
    assert key not in {st.state for st in stages}
    one_key, (one,) = sg.plan(params[:1], IDENTITY, tmp_path)
    assert (
        one_key == one.state == sg.run_hash({"params": params[0].as_dict(), "identity": IDENTITY})
    )
    # a warm start from stage 1's end state is stage 2 of the staged run
    _, (single,) = sg.plan([replace(params[1], start=stages[0].state)], IDENTITY, tmp_path)
    assert single.state == stages[1].state


def test_start_enters_the_cache_key_only_when_set():
    p = chain()[0]
    assert "start" not in p.as_dict()  # runs from rest keep the keys they always had
    warm = replace(p, start="0123456789abcdef")
    assert warm.as_dict()["start"] == "0123456789abcdef"
    assert run_key(p, IDENTITY) != run_key(warm, IDENTITY)
    assert SimParams(**warm.as_dict()) == warm and SimParams(**p.as_dict()) == p


def test_a_chain_is_on_one_bed():
    sg.check_chain(chain())
    with pytest.raises(ValueError, match="mass"):
        sg.check_chain([chain()[0], replace(chain()[1], mass=7.5)])
    with pytest.raises(ValueError, match="at least one"):
        sg.check_chain([])


def test_series_is_cut_into_stages_with_their_own_time():
    names = ["TimeStep", "stage", "rpm", "T_motor", "T_sand", "T_fric", "power", "ke"]
    steps = np.arange(10, 101, 10)
    stage = np.where(steps <= 40, 1, 2)
    data = np.column_stack([steps, stage] + [steps * (i + 1.0) for i in range(6)])
    log = (
        'print           "SANDCAL_STAGE_DONE ${stage} from ${s0} to $(step) steady ${steady}"\n'
        "SANDCAL_STAGE_DONE 1 from 0 to 40 steady 1\n"
        "SANDCAL_STAGE_DONE 2 from 40 to 100 steady 0\n"
    )
    spans = sg.finished_stages(log)
    assert spans == [sg.Span(1, 0, 40, True), sg.Span(2, 40, 100, False)]
    rows = rs.stage_rows(names, data, spans[1])
    ds = rs.series_dataset(names, rows, 1e-3, first_step=spans[1].first)
    np.testing.assert_allclose(ds["time"].values, (steps[4:] - 40) * 1e-3)
    assert np.all(ds["stage"].values == 2)
    np.testing.assert_array_equal(ds["rpm"].values, steps[4:])
    wrong = data.copy()
    wrong[5, 1] = 1
    with pytest.raises(ValueError, match="another stage"):
        rs.stage_rows(names, wrong, spans[1])


def test_mser_finds_the_end_of_a_transient():
    rng = np.random.default_rng(0)
    t = np.arange(1, 2001) * 1e-3  # 2 s sampled every ms
    y = 100.0 + rng.normal(0, 5, t.size)
    assert mser_truncation(t, y, 0.05) <= 0.1  # stationary: (almost) nothing to cut
    ramp = y - 60.0 * np.exp(-t / 0.1)  # a warm start forgetting the old drive
    d = mser_truncation(t, ramp, 0.05)
    assert 0.2 <= d <= 0.6
    assert math.isnan(mser_truncation(t[:100], y[:100], 0.05))


def test_unknown_or_foreign_start_states(tmp_path):
    sim = Simulator("smoke", workdir=tmp_path)
    assert not sim.has_state("0123456789abcdef")
    assert not sim.has_state("../../etc")
    res = sim._run(
        sg.plan([replace(chain()[0], start="0123456789abcdef")], IDENTITY, tmp_path)[1], tmp_path
    )
    assert res[0].status == "failed" and "not found" in res[0].reason


def test_a_warm_start_on_another_bed_is_refused(tmp_path, monkeypatch):
    import json

    from sandcal.dem import engine

    monkeypatch.setattr(engine, "lammps_version", lambda: "test")
    sim = Simulator("smoke", workdir=tmp_path)
    state = "0123456789abcdef"
    folder = tmp_path / "runs" / state
    folder.mkdir(parents=True)
    (folder / "end.restart").write_bytes(b"")
    other = replace(chain()[0], mass=7.5)
    meta = {"n_sand": 1, "mass": 7.5, "wall_s": 0.0}
    (folder / "state.json").write_text(
        json.dumps({"bed": sim._bed_key(other), "meta": meta, "params": other.as_dict()})
    )
    assert sim.has_state(state)
    warm = replace(chain()[0], start=state)
    res = sim._run(sg.plan([warm], IDENTITY, tmp_path / "runs")[1], tmp_path)
    assert res[0].status == "failed" and "of another bed" in res[0].reason
    # on its own bed it is the restart the run reads
    path, got = sim._start_state(replace(other, start=state))
    assert path == folder / "end.restart" and got == meta
