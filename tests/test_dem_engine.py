"""sandcal finds the wheel's MPI library itself, with or without LD_LIBRARY_PATH."""

import os
import subprocess
import sys

import pytest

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
