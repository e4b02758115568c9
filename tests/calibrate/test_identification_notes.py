"""The summary's words on a moist CED the data do not identify
(sandcal.calibrate.summary.identification_notes), on hand-made results."""

import json

import numpy as np
import pytest
import xarray as xr

from sandcal.calibrate.summary import CED_RSE_GOAL, identification_notes


def _result(ced, se, upper=(np.nan, np.nan, np.nan), bulk_calibrated=(0, 1, 1)):
    m = ("moisture", [0.0, 2.0, 4.0])
    return xr.Dataset(
        {
            "ced": ("moisture", np.array(ced, float)),
            "ced_se": ("moisture", np.array(se, float)),
            "ced_upper_95": ("moisture", np.array(upper, float)),
            "bulk_density_calibrated": ("moisture", np.array(bulk_calibrated)),
        },
        coords={"moisture": m},
        attrs={"settings": json.dumps({"ced_max": 100000.0})},
    )


def test_an_error_larger_than_the_value_is_not_identified_in_words():
    # step 19's 2 % CED: 9,072 +- 72,626 J/m^3, inside the search range
    notes = identification_notes(_result([0, 9072, 23415], [0, 72626, 28288]))
    assert notes[0].startswith("CED at 2 % is not identified: 9072 ± 72626 J/m^3")
    assert f"relative standard error {72626 / 9072:.0%}" in notes[0]
    assert "cannot tell cohesion from a looser bed" in notes[0]  # the bulk density is free
    # 4 %: 121 %, also within one error of 0
    assert notes[1].startswith("CED at 4 % is not identified")
    assert len(notes) == 2


def test_an_error_above_the_goal_is_loose_and_one_within_it_is_silent():
    loose, tight = 3000.0, 2000.0  # relative errors 30 % and 20 % of 10,000
    assert loose / 10000 > CED_RSE_GOAL > tight / 10000
    notes = identification_notes(
        _result([0, 10000, 10000], [0, loose, tight], bulk_calibrated=(0, 0, 0))
    )
    assert notes == [
        "CED at 2 % is identified only loosely: relative standard error 30% (the aim is 25% "
        "or less); the model's rpm does not respond to the CED at these points: points at "
        "more masses between free running and stall would narrow it."
    ]


@pytest.mark.parametrize(("upper", "words"), [(4000.0, "below 4000 J/m^3"), (1e5, "do not bound")])
def test_a_ced_at_zero_keeps_its_one_sided_limit(upper, words):
    notes = identification_notes(_result([0, 0, 10000], [0, 0, 500], upper=(np.nan, upper, np.nan)))
    assert len(notes) == 1 and notes[0].startswith(
        "CED at 2 % is not identified: consistent with 0"
    )
    assert words in notes[0]
