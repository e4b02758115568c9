"""Stage 3's trust region (``Settings.ced_trust``): the CED search does not go
more than a factor above the largest CED run so far, so a surrogate that is
linear in the CED is not extrapolated to a bound where no run has been."""

from __future__ import annotations

import math

import pytest

from _recorder import Recorder
from sandcal.calibrate.search import solve_wet
from sandcal.calibrate.settings import Settings


def test_the_limit_is_the_factor_over_the_largest_ced_run():
    s = Settings()  # ced_trust 3, floor 1000, ced_max 1e5
    assert s.ced_limit([]) == s.ced_max
    assert s.ced_limit([500.0, 2000.0]) == pytest.approx(3 * 2000.0)
    # runs at tiny CEDs still let the search reach 3 x the floor
    assert s.ced_limit([10.0]) == pytest.approx(3 * 1000.0)
    # never above the search bound
    assert s.ced_limit([60_000.0]) == s.ced_max
    assert Settings(ced_trust=0.0).ced_limit([2000.0]) == s.ced_max


class LinearSurrogate:
    """rpm = 300 - CED / 200: only a CED of 60,000 J/m^3 stalls the paddle."""

    def rpm(self, mo, mass, ced, period, t_stall, point, bulk):
        return 300.0 - ced / 200.0


def _solve(ced_hi):
    keys = [(4.0, 10.0, 400.0)]
    y = {keys[0]: 0.0}
    sig = {keys[0]: 10.0}
    ced, bulk = solve_wet(
        LinearSurrogate(), y, sig, Settings(), 4.0, keys, {400.0: 0.19}, {400.0: 3.0}, None, ced_hi
    )
    assert bulk is None  # the bulk density is not calibrated here
    return ced


def test_the_ced_search_stops_at_the_trust_limit_and_reaches_the_optimum_without_it():
    # without a limit the optimum of the surrogate: rpm 0 at 60,000
    assert _solve(None) == pytest.approx(60_000.0, rel=2e-3)
    # with runs up to 2,000 J/m^3 the next run goes to 3 x 2,000 at most
    limit = Settings().ced_limit([2000.0])
    ced = _solve(limit)
    assert ced <= limit * (1 + 1e-9)
    assert ced == pytest.approx(limit, rel=2e-3)
    # and within the limit, where the optimum lies inside, the limit changes nothing
    assert _solve(1e5) == pytest.approx(_solve(None), rel=1e-9)
    assert math.isfinite(ced)


def _steps(calls):
    """Each moist run's CED over the largest CED run before it (the first: inf)."""
    seen, out = [], []
    for p in calls:
        if p.mass > 0 and p.ced > 0:
            out.append(p.ced / max(max(seen, default=0.0), Settings().ced_trust_floor))
            seen.append(p.ced)
    return out, seen


def test_a_stand_in_calibration_climbs_to_a_large_ced_in_steps_of_the_trust_factor():
    from dataclasses import replace

    from sandcal.calibrate import calibrate
    from sandcal.standin import DEFAULT_TRUTH, StandIn, make_targets

    # at 4 % the true CED is 60,000 J/m^3: 7.5 times the 2 % one, beyond one step
    truth = replace(DEFAULT_TRUTH, ced={0.0: 0.0, 2.0: 8000.0, 4.0: 60_000.0})
    targets = make_targets(StandIn(), truth, seed=3)
    # without the trust region the search jumps from the 2 % CED far beyond 3x
    free = Recorder(StandIn())
    calibrate(targets, free, settings=Settings(max_runs=120, ced_trust=0.0))
    assert max(_steps(free.calls)[0][1:]) > 4.0
    sim = Recorder(StandIn())
    settings = Settings(max_runs=120)
    result = calibrate(targets, sim, settings=settings)
    steps, seen = _steps(sim.calls)
    # each run is at most ced_trust x the largest CED run before it
    assert max(steps[1:]) <= settings.ced_trust * 1.01, steps
    # more than one step was needed, and the search got there
    assert max(seen) > 3 * 8000.0
    est, se = float(result.ced.sel(moisture=4.0)), float(result.ced_se.sel(moisture=4.0))
    assert abs(est - 60_000.0) < 3 * se, (est, se)
