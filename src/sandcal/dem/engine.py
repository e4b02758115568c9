"""Running the LAMMPS executable of the ``lammps`` wheel in a subprocess.

The wheel's ``bin/lmp`` is a Python launcher around the real executable
``site-packages/lammps/lmp``; it finds ``libmpi.so.12`` of the ``mpich`` wheel
only after Python has started. sandcal calls the real executable through the
mpich wheel's ``mpirun`` and sets ``LD_LIBRARY_PATH`` itself, so a run never
depends on the user's environment and a crash of LAMMPS cannot take Python down.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)


@functools.cache
def mpi_libdir() -> Path:
    """Folder holding the mpich wheel's ``libmpi.so.12``."""
    from importlib import metadata

    try:
        for p in metadata.files("mpich") or []:
            if "libmpi.so" in str(p):
                return Path(p.locate()).resolve().parent
    except metadata.PackageNotFoundError:
        pass
    return Path(sys.prefix) / "lib"


def preload_mpi() -> None:
    """Load ``libmpi.so.12`` globally so that ``import lammps`` works in-process."""
    ctypes.CDLL(str(mpi_libdir() / "libmpi.so.12"), mode=ctypes.RTLD_GLOBAL)


@functools.cache
def lmp_executable() -> Path:
    """The real LAMMPS executable shipped in the ``lammps`` wheel."""
    import importlib.util

    spec = importlib.util.find_spec("lammps")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the 'lammps' wheel is not installed")
    exe = Path(list(spec.submodule_search_locations)[0]) / "lmp"
    if not exe.exists():
        raise FileNotFoundError(f"no LAMMPS executable at {exe}")
    return exe


@functools.cache
def mpirun_executable() -> Path:
    """The mpich wheel's ``mpirun`` (next to the interpreter, else on PATH)."""
    cand = Path(sys.prefix) / "bin" / "mpirun"
    if cand.exists():
        return cand
    found = shutil.which("mpirun")
    if found is None:
        raise FileNotFoundError("no mpirun found (install the 'mpich' wheel)")
    return Path(found)


def lammps_env() -> dict:
    """Environment of a LAMMPS subprocess: ours plus the MPI library folder first."""
    env = dict(os.environ)
    lib = str(mpi_libdir())
    old = env.get("LD_LIBRARY_PATH", "")
    env["LD_LIBRARY_PATH"] = lib + (":" + old if old else "")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def command(deck: str | os.PathLike, ranks: int = 1, log_file: str = "log.lammps") -> list[str]:
    """The command line ``mpirun -np N lmp -in deck -log log_file``."""
    return [
        str(mpirun_executable()),
        "-np",
        str(int(ranks)),
        str(lmp_executable()),
        "-nocite",
        "-in",
        str(deck),
        "-log",
        str(log_file),
    ]


@functools.cache
def lammps_version() -> str:
    """Version line of the LAMMPS executable, e.g. ``22 Jul 2025 - Update 4``."""
    out = subprocess.run(
        [str(lmp_executable()), "-h"],
        env=lammps_env(),
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout
    m = re.search(r"Simulator - (.+)", out)
    return m.group(1).strip() if m else "unknown"


#: Signals that stop a run from outside (Ctrl-C, a job scheduler, the out-of-memory
#: killer, a closed terminal): a run they end is interrupted, not failed.
OUTSIDE_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM, signal.SIGKILL, signal.SIGHUP})

# mpich's mpirun (hydra) reports a rank killed by signal n with this line and
# exits with status n itself (not 128 + n)
_HYDRA_SIGNAL_RE = re.compile(r"TERMINATED WITH THE EXIT STRING: .*\(signal (\d+)\)")


def ended_by_signal(returncode: int | None, tail) -> int | None:
    """The signal that ended a LAMMPS subprocess, or None.

    Measured with the wheels' ``mpirun``: when its ``lmp`` child is killed by
    signal n (SIGKILL, SIGTERM, SIGINT), mpirun exits with status n and prints
    ``YOUR APPLICATION TERMINATED WITH THE EXIT STRING: Killed (signal 9)``;
    when mpirun itself is killed by SIGKILL the status is -9. A status of
    128 + n (a shell in between) is read as signal n too.
    """
    if returncode is None or returncode == 0:
        return None
    if returncode < 0:
        return -returncode
    for line in reversed(list(tail)):
        m = _HYDRA_SIGNAL_RE.search(line)
        if m:
            return int(m.group(1))
    if returncode - 128 in OUTSIDE_SIGNALS:
        return returncode - 128
    return None


@dataclass
class Completed:
    """What came back from one LAMMPS subprocess.

    ``interrupted`` is True when the run was stopped from outside rather than
    ending by itself: it ran past ``timeout_s``, or a signal of
    :data:`OUTSIDE_SIGNALS` ended it (``signal``).
    """

    returncode: int | None
    wall_s: float
    timed_out: bool
    interrupted: bool = False
    tail: list[str] = field(default_factory=list)
    signal: int | None = None


_STEP_RE = re.compile(r"^\s*(\d+)\s+[-+0-9.eEnaif]")


def run_lammps(
    deck: str | os.PathLike,
    cwd: str | os.PathLike,
    *,
    ranks: int = 1,
    timeout_s: float = 3600.0,
    on_step=None,
    tail_lines: int = 60,
    log_file: str = "log.lammps",
) -> Completed:
    """Run ``mpirun -np ranks lmp -in deck`` in *cwd* and wait for it.

    Parameters
    ----------
    deck : path
        Input deck (relative to *cwd* or absolute).
    cwd : path
        Working folder of the run.
    ranks : int
        MPI ranks.
    timeout_s : float
        Wall-clock limit [s]; the whole process group is killed after it.
    on_step : callable or None
        Called with each thermo step number as the output streams in.
    tail_lines : int
        Lines of output kept for error messages.

    Returns
    -------
    Completed
        Never raises for a failing or interrupted LAMMPS; a Ctrl-C kills the run
        and re-raises.
    """
    tail: deque[str] = deque(maxlen=tail_lines)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        command(deck, ranks, log_file),
        cwd=cwd,
        env=lammps_env(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        start_new_session=True,
    )
    timed_out = threading.Event()

    def _kill():
        timed_out.set()
        _killpg(proc)

    timer = threading.Timer(timeout_s, _kill)
    timer.daemon = True
    timer.start()
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            tail.append(line.rstrip("\n"))
            if on_step is not None:
                m = _STEP_RE.match(line)
                if m:
                    on_step(int(m.group(1)))
        proc.wait()
    except KeyboardInterrupt:
        _killpg(proc)
        proc.wait()
        raise
    finally:
        timer.cancel()
        if proc.stdout is not None:
            proc.stdout.close()
    sig = ended_by_signal(proc.returncode, tail)
    return Completed(
        returncode=proc.returncode,
        wall_s=time.perf_counter() - t0,
        timed_out=timed_out.is_set(),
        interrupted=timed_out.is_set() or sig in OUTSIDE_SIGNALS,
        tail=list(tail),
        signal=sig,
    )


def _killpg(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
