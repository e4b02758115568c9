"""Self-consistency of the calibration through the real LAMMPS model (issue 9):
on a campaign made by the ``smoke`` DEM at a known truth, on a bed other than
the calibration's, ``calibrate`` recovers every parameter it reports.

The campaign (:func:`sandcal.synth.dem_targets.dem_targets`): 300 and 400 kPa
with the drive (period, T_stall) = (0.26 s, 3.0 N m) and (0.19 s, 3.5 N m);
dry sand (1550 kg/m^3) at 10 and 11.5 kg; 2 % moisture (1318 kg/m^3, CED
20,000 J/m^3) at 8 and 9.5 kg; bed seed 7 (the calibration fills seed 1 and
its replicate seed 2); 2 runs, 6 rpm per run, 25 rpm baseline spread.

Why these points. Probes of the smoke model (steady rpm, bed seed 1 / seed 7;
2026-12-16, sandcal commit a377a0e):

* dry, 400 kPa drive (0.19 s, 3.5 N m): 11 kg 115 / 89, 12.5 kg 40 / 44,
  14 kg 14 / 8 (near stall); with the fast calibration's weaker drive
  (0.19005 s, 2.32 N m) 8 kg 146 / 194 and 9 kg 9 / 108: between free and
  contact the smoke bed is bimodal, so no mass below 10 kg dry is used;
* 2 %, 9 kg, 400 kPa drive, CED 0 / 10,000 / 20,000 / 40,000 J/m^3:
  129 / 114, 90 / 114, 72 / 60, 5 / 0 rpm: the rpm falls with the CED, by
  about 3 rpm per 1,000 J/m^3 near 20,000, and stalls by 40,000;
* at a 500 kPa drive (0.15 s, 4.5 N m) the moist beds run at 100-230 rpm and
  answer the CED erratically (9 kg, CED 10,000 / 15,000 / 20,000:
  226 / 167 / 169 on seed 1, 236 / 211 / 180 on seed 7), so the test stays at
  the lower speeds of 300 and 400 kPa;
* at the chosen points and the truth, seed 1 / seed 7 (300 kPa; 400 kPa):
  dry 10 kg 45.6 / 70.0; 105.2 / 130.0, dry 11.5 kg 56.3 / 33.4; 57.3 / 84.8,
  2 % 8 kg 76.2 / 47.8; 126.2 / 113.9, 2 % 9.5 kg 29.7 / 23.9; 82.8 / 30.2:
  all in contact, none stalled, and one bed differs from the other by 6 to
  53 rpm (the calibration's DEM noise floor for smoke is 8.4 rpm).

Two campaigns tried before this one failed the check, and say what the smoke
model can and cannot do. At 400 / 500 kPa with (0.19 s, 3.5 N m) and
(0.15 s, 4.5 N m), dry 11 / 12.5 kg and 2 % 9 / 10.5 kg at CED 15,000, the
500 kPa stall torque came out 3.60 +- 0.09 N m against 4.5 (z = -10) and the
CED at the lower bound; with dry 12.5 / 14 kg and CED 20,000 the drive was
recovered (|z| <= 1.1) but the CED came out 2,400 +- 1,800 (z = -9.7): a
moist 9 kg bed that ran at 59 rpm on seed 7 ran at 141 on seed 1.

Measured 2026-12-16 on the 2-core development machine, niced, one MPI rank,
both cores busy with another calibration (load 3): 104 s of wall time for
the three tests, 60 s of CPU, so about a minute on one idle core (8 campaign
runs and 14 calibration runs). The check passed there with |z| <= 1.3 and
the CED at 23,200 +- 3,200 J/m^3 (16 %).
"""

import math

import numpy as np
import pytest

from sandcal.calibrate import Settings, calibrate
from sandcal.calibrate.settings import BED_SCATTER_RPM
from sandcal.synth.dem_targets import CALIBRATION_SEEDS, CampaignTruth, dem_targets, recovery

pytestmark = [pytest.mark.lammps, pytest.mark.slow]

TRUTH = CampaignTruth(
    period={300.0: 0.26, 400.0: 0.19},
    t_stall={300.0: 3.0, 400.0: 3.5},
    ced={0.0: 0.0, 2.0: 20000.0},
    bulk_density={0.0: 1550.0, 2.0: 1318.0},
)
MASSES = {0.0: [0.0, 10.0, 11.5], 2.0: [0.0, 8.0, 9.5]}
BED_SEED = 7


@pytest.fixture(scope="module")
def outcome(tmp_path_factory):
    dem = pytest.importorskip("sandcal.dem")
    work = tmp_path_factory.mktemp("self-consistency")
    sim = dem.Simulator(preset="smoke", workdir=work / "dem")
    targets = dem_targets(sim, TRUTH, MASSES, bed_seeds=(BED_SEED,), noise_seed=0)
    # the bulk density is not calibrated yet: the calibration gets the true one
    settings = Settings(
        t_stall_guess=3.0,
        bed_scatter_rpm=BED_SCATTER_RPM["smoke"],
        bulk_density=TRUTH.bulk_density,
        max_runs=40,
    )
    ds = calibrate(targets, sim, masses=MASSES, cache=work / "runs", settings=settings)
    return targets, ds, recovery(ds, TRUTH)


def test_the_campaign_is_in_contact_on_another_bed(outcome):
    targets, ds, _ = outcome
    assert targets.attrs["bed_seeds"] == [BED_SEED]
    assert BED_SEED not in set(ds.sim_seed.values) | set(CALIBRATION_SEEDS)
    loaded = targets.pooled_rpm.where(targets.mass > 0)
    base = targets.baseline_ref_rpm
    # every loaded point turns, and the sand slows it: the rpm answers the parameters
    assert float(loaded.min()) > 10.0
    assert bool((loaded < base - 50.0).sum() == (np.isfinite(loaded)).sum())
    assert ds.attrs["n_failed"] == 0, ds.attrs["failed_runs"]


def test_every_calibrated_parameter_lies_within_3_standard_errors(outcome):
    _, ds, rec = outcome
    table = rec.to_dataframe().to_string()
    assert {"period", "t_stall", "ced"} <= set(rec.parameter.values)
    for r in rec.to_dataframe().itertuples():
        if r.fixed:  # the CED of dry sand is 0 by definition
            assert r.estimate == r.truth, table
        else:
            assert math.isfinite(r.se) and r.se > 0, table
            assert abs(r.estimate - r.truth) <= 3 * r.se, table
    assert rec.attrs["worst_abs_z"] <= 3.0


def test_each_moist_ced_has_a_relative_standard_error_of_at_most_25_percent(outcome):
    _, _, rec = outcome
    wet = rec.to_dataframe().query("parameter == 'ced' and coordinate > 0")
    assert len(wet) == 1
    for r in wet.itertuples():
        assert r.se / r.truth <= 0.25, wet.to_string()
