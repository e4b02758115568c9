"""Replay `sandcal calibrate` (the demo's arguments) on a processed folder
whose run cache already holds the runs, with the `fast` noise floor set to a
given value: how a change to the search or the verification was measured on
an earlier step's runs without new simulations (step 16c of
docs/calibration.md: step 16b's cache at the floor then, 16.8 rpm).

    python benchmarks/replay_calibration.py PROCESSED FLOOR_RPM [extra calibrate args]

Run it from the repository root (labdata/ is read from there). A point the
cache lacks is simulated, as `sandcal calibrate` would.
"""

import sys

from sandcal.calibrate import settings
from sandcal.cli import main

if __name__ == "__main__":
    processed, floor, *extra = sys.argv[1:]
    settings.BED_SCATTER_RPM["fast"] = float(floor)
    argv = ["calibrate", "--processed", processed, "--points", "300,400,500", "--preset", "fast"]
    argv += ["--workers", "2", "--simulator", "dem", "--no-figures", *extra]
    sys.exit(main(argv))
