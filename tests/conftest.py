import os

import pytest

os.environ.setdefault("SANDCAL_NO_PROGRESS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_sessionfinish(session, exitstatus):
    # exit code 5 = no tests collected (e.g. a -k filter that matches nothing);
    # that is not a failure of the project.
    if exitstatus == pytest.ExitCode.NO_TESTS_COLLECTED:
        session.exitstatus = pytest.ExitCode.OK


@pytest.fixture(scope="module")
def beds(tmp_path_factory):
    """One bed cache per test module (the LAMMPS tests), so each bed is filled once."""
    return tmp_path_factory.mktemp("beds")
