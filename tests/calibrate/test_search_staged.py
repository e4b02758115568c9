"""The search's staged requests: which requests share a bed and in what order
they run, and a staged calibration on a simulator without ``run_stages``."""

import numpy as np

from _recorder import Recorder
from sandcal.calibrate import Settings, calibrate
from sandcal.calibrate.runner import make_params
from sandcal.calibrate.search import chain_requests
from sandcal.standin import StandIn, make_targets


def _req(mass, ced, period, bulk=1300.0, seed=1):
    p = make_params(mass, ced, period, 2.0 + 1.0 / period, seed=seed, bulk_density=bulk)
    return (p, {(2.0, mass, round(100 / period))}, "t")


def test_requests_on_one_bed_form_a_chain_in_increasing_drive():
    reqs = [
        _req(10.0, 5000.0, 0.15),
        _req(10.0, 5000.0, 0.26),
        _req(10.0, 5000.0, 0.19),
        _req(12.5, 5000.0, 0.19),  # another bed (mass), alone: a single run
        _req(10.0, 6000.0, 0.26),  # another bed (CED)
        _req(10.0, 6000.0, 0.15),
        _req(10.0, 5000.0, 0.19, seed=2),  # another bed (seed)
        _req(0.0, 0.0, 0.26),  # no sand: never chained
        _req(0.0, 0.0, 0.19),
    ]
    chains, singles = chain_requests(reqs)
    periods = sorted([[r[0].period for r in c] for c in chains])
    assert periods == [[0.26, 0.15], [0.26, 0.19, 0.15]]
    for c in chains:
        assert len({(r[0].mass, r[0].ced, r[0].bulk_density, r[0].seed) for r in c}) == 1
    assert sorted((r[0].mass, r[0].seed) for r in singles) == [
        (0.0, 1),
        (0.0, 1),
        (10.0, 2),
        (12.5, 1),
    ]
    assert len(singles) + sum(len(c) for c in chains) == len(reqs)


def test_staged_calibration_without_run_stages_equals_the_plain_one():
    """The stand-in has no run_stages: a chain falls back to one run per stage
    from rest, so the staged search must reach exactly the plain answer."""
    sim = StandIn()
    targets = make_targets(sim, seed=4)
    plain = calibrate(targets, sim)
    staged = calibrate(targets, sim, settings=Settings(staged=True))
    for name in ("period", "t_stall", "ced", "ced_se", "model_rpm"):
        assert np.allclose(plain[name].values, staged[name].values, equal_nan=True), name
    assert plain.attrs["n_simulations_new"] == staged.attrs["n_simulations_new"]


class StagedStandIn(Recorder):
    """The stand-in with ``run_stages``: each stage is the stand-in's cold
    result (its model has no history), so a staged calibration must reach the
    plain answer exactly, in fewer simulations; ``calls`` holds each
    simulation's stages."""

    def has_state(self, state):
        return True

    def __call__(self, p):
        return self.run_stages([p])[0]

    def run_stages(self, params):
        from dataclasses import replace

        self.calls.append(list(params))
        out = []
        for k, p in enumerate(params):
            res = self.sim(replace(p, start=""))
            out.append(replace(res, extra={"end_state": f"{p.mass}-{p.period}-{k}"}))
        return out


def test_staged_verification_runs_each_bed_as_one_simulation():
    """The verification rounds chain the points of a bed too, and the bed-seed
    replicates of a chain's stages are found: the same answer and table as the
    plain calibration, each point on as many beds, in fewer simulations."""
    sim = StandIn()
    targets = make_targets(sim, seed=4)
    settings = dict(verify_rounds=1, verify_seeds=2, max_runs=300)
    plain = calibrate(targets, sim, settings=Settings(**settings))
    staged_sim = StagedStandIn(sim)
    staged = calibrate(targets, staged_sim, settings=Settings(staged=True, **settings))
    for name in ("period", "t_stall", "ced", "ced_se", "model_rpm", "model_beds"):
        assert np.allclose(plain[name].values, staged[name].values, equal_nan=True), name
    assert np.nanmax(staged["model_beds"].values) == 2  # replicates were pooled
    stages = [str(s) for s in staged.sim_stage.values]
    assert "verify final" in stages and "verify seeds" in stages
    # every stage result is a run, but a chain of stages is one simulation
    assert sum(len(c) for c in staged_sim.calls) == staged.attrs["n_simulations_new"]
    assert len(staged_sim.calls) < plain.attrs["n_simulations_new"]
    assert max(len(c) for c in staged_sim.calls) == len(targets.point)  # a whole bed
