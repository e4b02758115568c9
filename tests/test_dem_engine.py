"""sandcal finds the wheel's MPI library itself, with or without LD_LIBRARY_PATH."""

import os
import signal
import subprocess
import sys

import pytest

from sandcal.dem import engine

CODE = """
from sandcal.dem.engine import preload_mpi
preload_mpi()
import lammps
lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
lmp.command("variable x equal 6*7")
print("x =", int(lmp.extract_variable("x")))
lmp.close()
"""


@pytest.mark.lammps
def test_python_module_imports_after_preload_without_ld_library_path():
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    proc = subprocess.run(
        [sys.executable, "-c", CODE], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert "x = 42" in proc.stdout


@pytest.mark.lammps
def test_lmp_subprocess_environment_points_at_the_mpi_library():
    from sandcal.dem.engine import lammps_env, mpi_libdir

    env = lammps_env()
    assert str(mpi_libdir()) in env["LD_LIBRARY_PATH"].split(os.pathsep)
    assert (mpi_libdir() / "libmpi.so.12").exists()


HYDRA_KILLED = [
    "===================================================================================",
    "=   BAD TERMINATION OF ONE OF YOUR APPLICATION PROCESSES",
    "=   PID 4242 RUNNING AT host",
    "=   EXIT CODE: 9",
    "=   CLEANING UP REMAINING PROCESSES",
    "=   YOU CAN IGNORE THE BELOW CLEANUP MESSAGES",
    "===================================================================================",
    "YOUR APPLICATION TERMINATED WITH THE EXIT STRING: Killed (signal 9)",
    "This typically refers to a problem with your application.",
]


@pytest.mark.parametrize(
    "rc, tail, sig",
    [
        (0, [], None),
        (1, ["ERROR: Lost atoms: original 10 current 9"], None),  # the model's own failure
        (9, HYDRA_KILLED, 9),  # what the wheel's mpirun returns when its lmp is SIGKILLed
        (
            15,
            [line.replace("Killed (signal 9)", "Terminated (signal 15)") for line in HYDRA_KILLED],
            15,
        ),
        (
            11,
            [
                line.replace("Killed (signal 9)", "Segmentation fault (signal 11)")
                for line in HYDRA_KILLED
            ],
            11,
        ),
        (-9, [], 9),  # mpirun itself killed
        (137, [], 9),  # 128 + n from a shell in between
        (9, [], None),  # a bare status 9 without mpirun's report is no signal
    ],
)
def test_ended_by_signal(rc, tail, sig):
    assert engine.ended_by_signal(rc, tail) == sig


def test_outside_signals():
    assert {signal.SIGKILL, signal.SIGTERM, signal.SIGINT} <= engine.OUTSIDE_SIGNALS
    assert signal.SIGSEGV not in engine.OUTSIDE_SIGNALS  # a crash of LAMMPS is a failure
