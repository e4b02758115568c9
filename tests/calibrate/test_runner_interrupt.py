"""A Ctrl-C while runs are under way in worker threads stops their processes too."""

import subprocess
import sys
import threading
import time

import pytest

from sandcal.calibrate.runner import RunCache, Runner, kill_children, make_params
from sandcal.seam import SimResult

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")


class SlowProcess:
    """A simulator whose run is a child process in its own session (as LAMMPS
    under mpirun is); the second request's run is a Ctrl-C."""

    def __init__(self):
        self.procs = []
        self.started = threading.Event()

    def identity(self):
        return {"simulator": "slow"}

    def estimate_cost(self, p):
        return 1.0

    def __call__(self, p):
        if p.mass == 2.0:
            self.started.wait(10)
            raise KeyboardInterrupt
        proc = subprocess.Popen(["sleep", "60"], start_new_session=True)
        self.procs.append(proc)
        self.started.set()
        proc.wait()
        return SimResult("interrupted", reason="killed")


def test_ctrl_c_kills_the_runs_in_the_worker_threads(tmp_path):
    sim = SlowProcess()
    runner = Runner(sim, RunCache(tmp_path), workers=2)
    reqs = [(make_params(m, 0.0, 0.2, 3.0), set(), "t") for m in (1.0, 2.0)]
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        runner.run(reqs)
    assert sim.procs, "the slow run had started"
    proc = sim.procs[0]
    proc.wait(timeout=10)  # killed, not left to sleep its 60 s
    assert proc.returncode == -9
    assert time.perf_counter() - t0 < 30
    assert len(RunCache(tmp_path)) == 0  # nothing interrupted is cached


def test_kill_children_leaves_this_process_alone():
    proc = subprocess.Popen(["sleep", "30"])  # in our own process group
    assert kill_children() >= 1
    proc.wait(timeout=10)
    assert proc.returncode == -9
