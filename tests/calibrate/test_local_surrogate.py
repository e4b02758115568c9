"""``Settings.surrogate = "local"`` (``--surrogate local``): the anchors
weighted by how near each run's bed is, on anchor rows whose answer is known,
and a stand-in calibration steered by it (no LAMMPS)."""

import json
import math

import numpy as np
import pytest

from sandcal.calibrate import Settings, calibrate
from sandcal.calibrate.calibration import search
from sandcal.calibrate.surrogate import SURROGATES, LocalSurrogate, Surrogate
from sandcal.standin import StandIn, make_targets


def _local(rows):
    S = object.__new__(LocalSurrogate)
    S.anchors = {(2.0, 7.5): rows}
    return S


def test_the_correction_is_the_nearness_weighted_mean_shrunk_by_the_prior():
    # two beds: CED 0 and 20,000 J/m^3 at one bulk density, log-ratios -0.2 and +0.3
    rows = [(10.0, -0.2, 0.0, 1300.0), (20.0, -0.2, 0.0, 1300.0)]
    rows += [(10.0, 0.3, 20000.0, 1300.0), (20.0, 0.3, 20000.0, 1300.0)]
    S = _local(rows)
    d = (math.log1p(20.0) - math.log1p(0.0)) / LocalSurrogate.ced_scale
    k = math.exp(-0.5 * d * d)  # the other bed's weight
    a0 = (2 * -0.2 + 2 * k * 0.3) / (2 + 2 * k + LocalSurrogate.prior)
    assert S._corr(2.0, 7.5, ced=0.0, bulk=1300.0)[0] == pytest.approx(a0, rel=1e-12)
    a1 = (2 * k * -0.2 + 2 * 0.3) / (2 + 2 * k + LocalSurrogate.prior)
    assert S._corr(2.0, 7.5, ced=20000.0, bulk=1300.0)[0] == pytest.approx(a1, rel=1e-12)
    # a bed far from both (much looser): the weights vanish, the prior wins
    far = S._corr(2.0, 7.5, ced=0.0, bulk=500.0)[0]
    assert abs(far) < 1e-3
    assert S._corr(4.0, 12.5) == (0.0, 0.0, 0.0, 0.0, 0.0)  # no anchor, no correction


def test_the_global_surrogate_ignores_the_bed_within_a_mass():
    rows = [(10.0, -0.2, 0.0, 1300.0), (10.0, 0.3, 20000.0, 1300.0)]
    S = object.__new__(Surrogate)
    S.corr = {(2.0, 7.5): (0.05, 0.0, 10.0, 10.0, 10.0)}
    S.anchors = {(2.0, 7.5): rows}
    assert S._corr(2.0, 7.5, 0.0, 1300.0) == S._corr(2.0, 7.5, 20000.0, 500.0)


def test_a_calibration_steered_by_the_local_surrogate():
    targets = make_targets(StandIn(), seed=0)
    st, _ = search(targets, StandIn(), settings=Settings(surrogate="local"))
    assert type(st.S) is LocalSurrogate and SURROGATES["local"] is LocalSurrogate
    truth = {2.0: 4000.0, 4.0: 8000.0}  # make_targets' default truth
    for m, e in truth.items():
        assert st.theta.ced[m] == pytest.approx(e, rel=0.35)
    ds = calibrate(targets, StandIn(), settings=Settings(surrogate="local"))
    assert json.loads(ds.attrs["settings"])["surrogate"] == "local"
    assert np.all(np.isfinite(ds["ced_se"].values))


def test_cli_takes_only_a_known_surrogate(standin_cli, capsys):
    from sandcal.cli import main

    _, argv = standin_cli
    try:
        rc = main([*argv, "--surrogate", "neural"])
    except SystemExit as e:  # argparse's own refusal
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err
    assert "--surrogate" in err and "neural" in err and "Traceback" not in err
