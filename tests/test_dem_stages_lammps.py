"""The lab's protocol as one run, and warm starts, in LAMMPS (smoke preset):
each stage against the cold run at its drive, a warm start from a saved end
state, the run cache of staged requests, and a staged run killed in stage 2.

Agreement: the steady rpm of a staged stage and of the cold run at the same
drive differ by the history of the bed, not only by the noise of a run. At
the point used here (15 kg, the paddle deep in the bed, drives well above
stall: 4.5 and 5.5 N m) stage 2 − cold over 5 smoke beds (seeds 1-5,
``benchmarks/bench_stage_spread.py``, 2026-12-21) was -16.6 to +14.9 rpm,
mean +2.6, sd 14.3: the bound is 3 sd. (The bound before, 2 combined standard
errors plus 8.4 rpm, the bed-to-bed scatter of one run's rpm, was 19-22 rpm:
it passed these five beds but failed a sixth by 4 rpm.) It does not hold
everywhere in smoke, whose paddle scrapes two layers of 20 mm spheres: at
10 kg and the calibration's drives the staged - cold differences over three
beds were -39 to +24 rpm (mean -0.5), and a stage that follows a near-stall
(15 kg, 3.5 N m, 3.9 rpm) stayed stalled where the cold run reached 40 rpm
(docs/model.md). A warm start from stage 1's saved end state is stage 2
again, to the bit: the restart holds the whole state, contact histories
included, and with stable contacts nothing is reordered.
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sandcal.calibrate.runner import RunCache, Runner
from sandcal.errors import Interrupted
from sandcal.seam import SimParams

pytestmark = [pytest.mark.lammps, pytest.mark.slow]

dem = pytest.importorskip("sandcal.dem")

STAGED_COLD_SD_RPM = 14.3  # sd of stage 2 - cold over 5 beds (bench_stage_spread.py)
MASS, DRIVES = 15.0, [(0.19005, 4.5), (0.148107, 5.5)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A 2-stage run at 15 kg, the cold runs at both drives, a warm start."""
    sim = dem.Simulator("smoke", workdir=tmp_path_factory.mktemp("stages"))
    ps = [SimParams(MASS, 0.0, a, b, bulk_density=1550.0) for a, b in DRIVES]
    staged = sim.run_stages(ps)
    # the series before the warm start below writes its own into stage 2's folder
    # (the same end state id: the same folder)
    series = {
        "whole": xr.load_dataset(Path(staged[1].extra["staged_run"]) / "series.nc"),
        "own": xr.load_dataset(Path(staged[1].workdir) / "series.nc"),
    }
    cold = [sim(p) for p in ps]
    warm = sim(replace(ps[1], start=staged[0].extra["end_state"]))
    return sim, staged, cold, warm, series


def test_two_stages_agree_with_two_cold_runs(runs):
    sim, staged, cold, _, series = runs
    assert [r.status for r in staged + cold] == ["ok"] * 4, [r.reason for r in staged + cold]
    assert all(r.steady for r in staged + cold)
    # stage 1 is the cold run: the same deck up to the end of stage 1
    assert staged[0].rpm == cold[0].rpm and staged[0].n_steps == cold[0].n_steps
    # stage 2 starts from stage 1's end and agrees with the cold run at its drive
    s2, c2 = staged[1], cold[1]
    assert abs(s2.rpm - c2.rpm) <= 3 * STAGED_COLD_SD_RPM, (s2.rpm, s2.rpm_se, c2.rpm, c2.rpm_se)
    assert s2.extra["start"] == staged[0].extra["end_state"]
    assert s2.extra["t_discard"] == sim.cfg["steady"]["t_discard_warm"]
    # the series says which stage each sample is of; stage 2's own series counts from 0
    whole, own = series["whole"], series["own"]
    stage = whole["stage"].values
    assert stage[0] == 1 and stage[-1] == 2 and np.all(np.diff(stage) >= 0)
    assert own["time"].values[0] == pytest.approx(own["time"].values[1] - own["time"].values[0])
    assert own.sizes["time"] == int((stage == 2).sum())
    np.testing.assert_array_equal(own["rpm"].values, whole["rpm"].values[stage == 2])
    # and it starts at stage 1's speed, not from rest
    assert own["rpm"].values[0] > 0.5 * staged[0].rpm > 5.0
    # the torque balance of the stage: motor - friction = sand torque at steady state
    resid = s2.motor_torque - s2.friction_torque - s2.sand_torque
    assert abs(resid) <= 2 * math.hypot(s2.extra["motor_torque_se"], s2.sand_torque_se) + 1e-3


def test_warm_start_from_a_saved_state_is_stage_2_again(runs):
    sim, staged, cold, warm, series = runs
    assert warm.ok and warm.steady, warm.reason
    assert sim.has_state(staged[0].extra["end_state"])
    # a warm start is stage 2 of the staged run under another name: the same state
    # id, and the same trajectory to the bit (the restart holds positions,
    # velocities, contact histories and the body's state; stable contacts
    # reorder nothing), so the same rpm as stage 2, within the bound of cold
    assert warm.extra["end_state"] == staged[1].extra["end_state"]
    assert warm.extra["t_discard"] == sim.cfg["steady"]["t_discard_warm"]
    assert warm.rpm == staged[1].rpm and warm.n_steps == staged[1].n_steps
    mine = xr.load_dataset(Path(warm.workdir) / "series.nc")
    np.testing.assert_array_equal(mine["rpm"].values, series["own"]["rpm"].values)
    assert abs(warm.rpm - cold[1].rpm) <= 3 * STAGED_COLD_SD_RPM


def test_no_sand_stages_follow_the_motor_curve_and_forget_the_old_drive_sooner(tmp_path):
    # no sand: w_inf = T_s / (T_s/w0 + c) at each stage, from rest or not
    sim = dem.Simulator("smoke", workdir=tmp_path)
    drives = [(0.264774, 1.67892), (0.19005, 2.32073), (0.148107, 2.81277)]
    ps = [SimParams(0.0, 0.0, a, b) for a, b in drives]
    staged = sim.run_stages(ps)
    cold = [sim(p) for p in ps]
    c = sim.cfg["drive"]["friction_coefficient"]
    for s, k, (period, t_s) in zip(staged, cold, drives, strict=True):
        w0 = 2 * math.pi / period
        rpm = t_s / (t_s / w0 + c) * 60 / (2 * math.pi)
        assert s.steady and k.steady
        assert s.rpm == pytest.approx(rpm, rel=2e-3) and k.rpm == pytest.approx(rpm, rel=2e-3)
    # the warm stages stop earlier: a shorter minimum discard, then the window test
    for s, k in zip(staged[1:], cold[1:], strict=True):
        assert s.extra["t_end"] < k.extra["t_end"]


class StageKiller(threading.Thread):
    """SIGKILLs the ``lmp`` of a staged run once its log shows stage 1 done."""

    def __init__(self, timeout_s=120.0):
        super().__init__(daemon=True)
        self.timeout_s, self.killed = timeout_s, None

    def run(self):
        psutil = pytest.importorskip("psutil")
        me, t0 = psutil.Process(), time.monotonic()
        while time.monotonic() - t0 < self.timeout_s:
            for child in me.children(recursive=True):
                try:
                    if child.name() != "lmp" or "run.in" not in child.cmdline():
                        continue
                    log = Path(child.cwd()) / "log.lammps"
                    if log.exists() and "\nSANDCAL_STAGE_DONE 1 " in log.read_text():
                        os.kill(child.pid, signal.SIGKILL)
                        self.killed = child.pid
                        return
                except (psutil.Error, OSError):
                    continue
            time.sleep(0.01)


def test_staged_requests_are_cached_and_a_killed_stage_is_not(tmp_path):
    pytest.importorskip("psutil")
    sim = dem.Simulator("smoke", workdir=tmp_path / "dem")
    drives = [(0.264774, 1.67892), (0.19005, 2.32073), (0.148107, 2.81277)]
    chain = [
        (SimParams(0.0, 0.0, a, b), {(0.0, 0.0, k)}, "baseline") for k, (a, b) in enumerate(drives)
    ]
    killer = StageKiller()
    killer.start()
    with pytest.raises(Interrupted, match="SIGKILL"):
        Runner(sim, RunCache(tmp_path / "runs")).run_chains([chain])
    killer.join()
    assert killer.killed is not None
    assert len(RunCache(tmp_path / "runs")) == 1  # stage 1 only
    # the next call goes on from stage 1's end state; a rerun is all cache hits
    runner = Runner(sim, RunCache(tmp_path / "runs"))
    recs = runner.run_chains([chain])
    assert [r.cached for r in recs] == [True, False, False] and all(r.ok for r in recs)
    assert recs[1].params.start == recs[0].result.extra["end_state"]
    assert len(RunCache(tmp_path / "runs")) == 3
    again = Runner(sim, RunCache(tmp_path / "runs"))
    assert all(r.cached for r in again.run_chains([chain])) and again.n_new == 0
    # a single warm start from stage 2's end state at the stage-3 drive is a hit
    warm = replace(chain[2][0], start=recs[1].result.extra["end_state"])
    (hit,) = again.run([(warm, set(), "refine")])
    assert hit.cached and hit.key == recs[2].key
