"""A LAMMPS run stopped from outside is *interrupted*, not failed: a real ``lmp``
process of a smoke-preset run is killed by its PID."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from _recorder import Recorder
from sandcal.calibrate.runner import RunCache, run_key
from sandcal.errors import Interrupted
from sandcal.seam import SimParams

pytestmark = [pytest.mark.lammps, pytest.mark.slow]

psutil = pytest.importorskip("psutil")
dem = pytest.importorskip("sandcal.dem")


class Killer(threading.Thread):
    """Sends *sig* to the first ``lmp`` child of this process that runs ``run.in``."""

    def __init__(self, sig=signal.SIGKILL, timeout_s=120.0):
        super().__init__(daemon=True)
        self.sig, self.timeout_s, self.killed = sig, timeout_s, None

    def run(self):
        me, t0 = psutil.Process(), time.monotonic()
        while time.monotonic() - t0 < self.timeout_s:
            for child in me.children(recursive=True):
                try:
                    if child.name() == "lmp" and "run.in" in child.cmdline():
                        time.sleep(0.2)  # let LAMMPS start its run
                        os.kill(child.pid, self.sig)
                        self.killed = child.pid
                        return
                except psutil.Error:  # gone meanwhile
                    continue
            time.sleep(0.02)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_killed_lmp_is_an_interrupted_run(tmp_path, sig):
    sim = dem.Simulator(preset="smoke", workdir=tmp_path)
    p = SimParams(mass=0.0, ced=0.0, period=0.2, t_stall=3.0)
    killer = Killer(sig)
    killer.start()
    res = sim(p)
    killer.join()
    assert killer.killed is not None
    assert res.status == "interrupted", res.reason
    assert f"by {sig.name}" in res.reason
    again = sim(p)  # the same run, when not disturbed, is a result
    assert again.status == "ok" and again.steady


def test_timeout_of_the_call_is_an_interrupted_run(tmp_path):
    sim = dem.Simulator(preset="smoke", workdir=tmp_path, timeout_s=0.05)
    res = sim(SimParams(mass=0.0, ced=0.0, period=0.2, t_stall=3.0))
    assert res.status == "interrupted" and "timed out" in res.reason


def test_calibration_with_a_killed_lmp_repeats_that_run_at_full_time_step(tmp_path):
    """The acceptance of issue 12: kill an ``lmp`` of a running calibration by
    its PID; the call stops resumably, nothing is cached for that run; the next
    call runs it again at dt_scale 1 and does not list it among failed runs."""
    from sandcal.calibrate import Settings, calibrate
    from sandcal.standin import Truth, make_targets

    truth = Truth(period={400.0: 0.2}, t_stall={400.0: 3.0}, ced={0.0: 0.0})
    targets = make_targets(truth=truth, masses={0.0: (0.0, 10.0)}, seed=0)
    targets["baseline_ref_rpm"][:] = 290.0
    targets["pooled_rpm"].loc[dict(mass=0.0)] = 290.0
    targets["pooled_rpm"].loc[dict(mass=10.0)] = 150.0
    targets["pooled_rpm_se"][:] = 8.0
    settings = Settings(t_stall_guess=3.0, max_runs=2, replicates=0)
    sim = dem.Simulator(preset="smoke", workdir=tmp_path / "dem")
    cache = tmp_path / "runs"

    first = Recorder(sim)
    killer = Killer(signal.SIGKILL)
    killer.start()
    with pytest.raises(Interrupted, match="SIGKILL") as info:
        calibrate(targets, first, cache=cache, settings=settings)
    killer.join()
    assert isinstance(info.value, KeyboardInterrupt)  # exit 130 through the CLI
    killed = first.calls[-1]
    assert killed.dt_scale == 1.0
    assert all(p.dt_scale == 1.0 for p in first.calls)  # no retry at dt_scale 0.5
    key = run_key(killed, sim.identity())
    assert RunCache(cache).get(key) is None  # not cached as a result

    second = Recorder(sim)
    ds = calibrate(targets, second, cache=cache, settings=settings)
    assert killed in second.calls  # run again, at the same (full) time step
    assert all(p.dt_scale == 1.0 for p in second.calls)
    assert json.loads(ds.attrs["failed_runs"]) == []
    status = dict(zip(ds.sim_key.values, ds.sim_status.values, strict=True))
    assert status[key] == "ok"
    assert RunCache(cache).get(key).ok
