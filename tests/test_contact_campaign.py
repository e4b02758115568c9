"""benchmarks/contact_campaign.py: the baseline is the seed-1 run at exactly the
calibration's parameters, and the figures are the RMS and max of model -
experiment over the calibration's points, per moisture and in all."""

import math
import sys

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from _bench import ROOT, load_bench, unload


@pytest.fixture(scope="module")
def bench():
    with pytest.MonkeyPatch.context() as mp:  # it imports its sibling bench_verify.py
        mp.syspath_prepend(str(ROOT / "benchmarks"))
        mod = load_bench("contact_campaign.py")
        yield mod
        unload(mod)
        sys.modules.pop("bench_verify", None)


def calibration():
    """Two moistures, no sand and 10 kg, one pressure point."""
    moist = [0.0, 2.0]
    mass = [0.0, 10.0]
    point = [300.0]
    exp = np.array([[[200.0], [150.0]], [[200.0], [90.0]]])
    model = np.array([[[203.0], [146.0]], [[203.0], [50.0]]])
    return xr.Dataset(
        {
            "period": ("point", [0.2654]),
            "t_stall": ("point", [2.04]),
            "ced": ("moisture", [0.0, 0.0]),
            "bulk_density": ("moisture", [1548.1, 1045.1]),
            "bulk_density_calibrated": ("moisture", [1, 1]),
            "experiment_rpm": (("moisture", "mass", "point"), exp),
            "model_rpm": (("moisture", "mass", "point"), model),
            "difference": (("moisture", "mass", "point"), model - exp),
        },
        coords={"moisture": moist, "mass": mass, "point": point},
    ).transpose("moisture", "mass", "point")


def variant(rpm_dry, rpm_moist):
    pts = []
    for mo, rpm, e in ((0.0, rpm_dry, 150.0), (2.0, rpm_moist, 90.0)):
        pts.append(
            dict(
                moisture=mo,
                mass_kg=10.0,
                point_kPa=300.0,
                verified_rpm=rpm,
                verified_rpm_se=2.0,
                experiment_rpm=e,
            )
        )
    return {"points": pts}


def runs(rows):
    cols = ["mass_kg", "ced_J_m3", "bulk_density_kg_m3", "period_s", "t_stall_Nm", "seed", "rpm"]
    return pd.DataFrame(rows, columns=cols)


def test_baseline_is_the_seed_1_run_at_the_rounded_bulk_density(bench):
    ds = calibration()
    df = runs(
        [
            (10.0, 0.0, 1550.0, 0.2654, 2.04, 2, 999.0),  # another bed
            (10.0, 0.0, 1550.0, 0.2654, 2.04, 1, 152.0),  # the one
            (10.0, 0.0, 1550.0, 0.2700, 2.04, 1, 888.0),  # another drive
            (10.0, 0.0, 1045.0, 0.2654, 2.04, 1, 47.0),
        ]
    )
    assert bench.baseline_rpm(df, ds, 0.0, 10.0, 300.0) == (152.0, "run")
    assert bench.baseline_rpm(df, ds, 2.0, 10.0, 300.0) == (47.0, "run")
    # no run: the table's value
    assert bench.baseline_rpm(df.iloc[:1], ds, 0.0, 10.0, 300.0) == (146.0, "table")


def test_figures_over_the_points_with_and_without_sand(bench):
    ds = calibration()
    df = runs(
        [(10.0, 0.0, 1550.0, 0.2654, 2.04, 1, 152.0), (10.0, 0.0, 1045.0, 0.2654, 2.04, 1, 47.0)]
    )
    res = bench.compare(variant(170.0, 85.0), df, ds)
    # the no-sand points keep the calibration's difference (+3) in every model
    base_all = [3.0, 152 - 150, 3.0, 47 - 90]
    var_all = [3.0, 170 - 150, 3.0, 85 - 90]
    mixed_all = [3.0, 152 - 150, 3.0, 85 - 90]
    for name, d in (("baseline", base_all), ("variant", var_all), ("moist_only", mixed_all)):
        rms, mx, n = res[name]["all"]
        assert n == 4
        assert rms == pytest.approx(math.sqrt(np.mean(np.square(d))))
        assert mx == pytest.approx(max(abs(x) for x in d))
    assert res["moist_only"][0.0][0] == pytest.approx(res["baseline"][0.0][0])
    assert res["moist_only"][2.0][0] == pytest.approx(res["variant"][2.0][0])
    assert res["variant"][2.0] == pytest.approx((math.sqrt((9 + 25) / 2), 5.0, 2))
