"""Reading fix ave/time output (sandcal.io.lammps)."""

import numpy as np

from sandcal.io.lammps import read_ave_time

SERIES = """\
# Time-averaged data for fix series
# TimeStep v_rpm v_T_motor v_T_sand v_T_fric v_power v_ke
25 3.1 2.9 0.0 3.2e-04 0.95 1.2e-03
50 6.2 2.8 0.1 6.5e-04 1.81 1.3e-03
75 9.0 2.7 0.2 9.4e-04 2.5
"""


def test_reads_columns_and_drops_a_truncated_last_row(tmp_path):
    p = tmp_path / "series.dat"
    p.write_text(SERIES)
    names, data = read_ave_time(p)
    assert names == ["TimeStep", "rpm", "T_motor", "T_sand", "T_fric", "power", "ke"]
    assert data.shape == (2, 7)
    assert data[1, 0] == 50 and data[1, 1] == 6.2


def test_nan_and_garbage(tmp_path):
    p = tmp_path / "series.dat"
    p.write_text(SERIES.splitlines()[1] + "\n25 nan 1 2 3 4 5\n50 x 1 2 3 4 5\n")
    names, data = read_ave_time(p)
    assert data.shape == (1, 7) and np.isnan(data[0, 1])


def test_empty_file(tmp_path):
    p = tmp_path / "series.dat"
    p.write_text("")
    names, data = read_ave_time(p)
    assert names == [] and data.shape == (0, 0)
