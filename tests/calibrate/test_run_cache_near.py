"""A run cache made on one machine resumes a calibration on another: an entry
whose solved parameters differ from a run's only in their last digit is that
run (``RunCache.find``), and the search then fits what was run."""

import json

import pytest

from sandcal.calibrate.runner import CED_SAME, RunCache, Runner, make_params, near, run_key
from sandcal.seam import SimResult


class Counting:
    """A simulator that counts its calls; rpm = 100 * t_stall."""

    def __init__(self, name="counting"):
        self.calls = []
        self.name = name

    def identity(self):
        return {"simulator": self.name, "preset": "fast"}

    def estimate_cost(self, p):
        return 1.0

    def __call__(self, p):
        self.calls.append(p)
        return SimResult("ok", rpm=100.0 * p.t_stall, rpm_se=0.5, steady=True)


def _seed_cache(root, params, sim):
    """A cache folder holding one finished run of *sim* at *params*."""
    runner = Runner(sim, RunCache(root))
    (rec,) = runner.run([(params, set(), "made elsewhere")])
    return rec


def _d(**kw):
    base = make_params(10.0, 25649.0, 0.190416, 3.89803, bulk_density=1025.0).as_dict()
    return {**base, **kw}


@pytest.mark.parametrize(
    ("wanted", "same"),
    [
        ({"t_stall": 3.89802}, True),  # 1 unit of the 6th digit (the case that was met)
        ({"t_stall": 3.89805}, True),  # 2 units
        ({"t_stall": 3.89806}, False),  # 3 units: another run
        ({"period": 0.190415}, True),
        ({"period": 0.190419}, False),
        ({"ced": 25649.2}, True),
        ({"ced": 25650.0}, True),  # 10 units of its 6th digit, but 1 J/m^3
        ({"ced": 25658.0}, True),
        ({"ced": 25659.1}, False),  # 10.1 J/m^3 (CED_SAME)
        ({"bulk_density": 1025.01}, True),
        ({"bulk_density": 1025.1}, False),
        ({"mass": 10.00001}, False),  # not a solved parameter: exact only
        ({"seed": 2}, False),
        ({"dt_scale": 0.5}, False),
    ],
)
def test_near_allows_the_last_digit_of_solved_parameters_only(wanted, same):
    assert near(_d(), _d(**wanted)) is same
    assert near(_d(**wanted), _d()) is same  # symmetric


def test_near_at_a_decade_and_at_zero():
    # 9.99999 and 10.0000 differ by one unit of 9.99999's last digit
    assert near(_d(t_stall=9.99999), _d(t_stall=10.0))
    assert near(_d(t_stall=1.00002), _d(t_stall=1.0))
    assert not near(_d(t_stall=1.00003), _d(t_stall=1.0))
    assert near(_d(ced=0.0), _d(ced=0.0))
    assert near(_d(ced=0.0), _d(ced=0.001))  # a CED the DEM cannot feel
    with_start = {**_d(), "start": "end-of-stage-1"}
    assert not near(_d(), with_start)  # a warm start is another run
    sand = make_params(10.0, 0.0, 0.2, 3.0, sand=(("wall_friction", 0.2),)).as_dict()
    assert not near(make_params(10.0, 0.0, 0.2, 3.0).as_dict(), sand)


def test_a_run_one_digit_off_is_found_in_a_cache_made_elsewhere(tmp_path):
    made = make_params(10.0, 25649.0, 0.190416, 3.89803, bulk_density=1025.0)
    elsewhere = Counting()
    _seed_cache(tmp_path, made, elsewhere)
    assert len(elsewhere.calls) == 1

    here = Counting()  # a new process on another machine: a fresh cache object
    runner = Runner(here, RunCache(tmp_path))
    wanted = make_params(10.0, 25649.0, 0.190416, 3.89802, bulk_density=1025.0)
    (rec,) = runner.run([(wanted, set(), "resumed")])
    assert here.calls == []  # nothing was run again
    assert runner.n_new == 0 and rec.cached
    assert rec.key == run_key(wanted, here.identity())  # filed under the run asked for
    assert rec.params == made  # ... with the parameters it was run at
    assert rec.result.rpm == pytest.approx(100.0 * 3.89803)
    assert runner.can_run([wanted])
    assert runner.cached(rec.key, wanted, "again", set()).params == made


def test_a_run_three_digits_off_or_of_another_simulator_is_run(tmp_path):
    made = make_params(10.0, 0.0, 0.190416, 3.89803, bulk_density=1025.0)
    _seed_cache(tmp_path, made, Counting())
    other = Counting("another preset")
    (rec,) = Runner(other, RunCache(tmp_path)).run([(made, set(), "t")])
    assert len(other.calls) == 1 and not rec.cached  # its identity differs

    here = Counting()
    far = make_params(10.0, 0.0, 0.190416, 3.89806, bulk_density=1025.0)
    (rec,) = Runner(here, RunCache(tmp_path)).run([(far, set(), "t")])
    assert here.calls == [far] and rec.params == far


def test_an_entry_written_after_the_index_was_read_is_found(tmp_path):
    sim = Counting()
    cache = RunCache(tmp_path)
    runner = Runner(sim, cache)
    a = make_params(10.0, 0.0, 0.2, 3.0)
    runner.run([(a, set(), "t")])  # reads the index (a miss), then writes a's entry
    assert cache._index is not None
    b = make_params(12.5, 0.0, 0.2, 3.0)
    runner.run([(b, set(), "t")])
    b_off = make_params(12.5, 0.0, 0.200001, 3.0)
    fresh = Runner(sim, cache)  # same cache object: in-memory index, not re-read
    (rec,) = fresh.run([(b_off, set(), "t")])
    assert len(sim.calls) == 2 and rec.params == b


def test_a_torn_entry_is_skipped_not_fatal(tmp_path):
    made = make_params(10.0, 0.0, 0.2, 3.0)
    _seed_cache(tmp_path, made, Counting())
    (tmp_path / ("0" * 64 + ".json")).write_text('{"key": "00", "par')  # torn
    (tmp_path / ("1" * 64 + ".json")).write_text(json.dumps({"no": "key"}))
    here = Counting()
    off = make_params(10.0, 0.0, 0.200001, 3.0)
    (rec,) = Runner(here, RunCache(tmp_path)).run([(off, set(), "t")])
    assert here.calls == [] and rec.params == made


def test_runs_a_few_j_per_m3_of_ced_apart_are_the_same_run():
    # the search's solves put a CED the data do not fix at a few J/m^3, with
    # other digits on another machine (measured: 1.34972 here, 3.18372 there)
    assert CED_SAME == 10.0
    assert near(_d(ced=1.34972), _d(ced=3.18372))
    assert near(_d(ced=3.18372), _d(ced=12.5))  # 9.3 J/m^3
    assert not near(_d(ced=1.0), _d(ced=11.5))
    assert near(_d(ced=0.0), _d(ced=4.26933))  # measured: 4.27 there, 0 here
    assert not near(_d(ced=0.0), _d(ced=10.0))
    assert not near(_d(ced=1.34972, t_stall=3.9), _d(ced=3.18372))  # the drive still counts


def test_the_closest_of_several_entries_stands_for_a_run(tmp_path):
    sim = Counting()
    runner = Runner(sim, RunCache(tmp_path))
    made = [make_params(7.5, c, 0.265038, 1.80698, bulk_density=965.0) for c in (9.0, 3.18372)]
    runner.run([(p, set(), "elsewhere") for p in made])
    here = Counting()
    wanted = make_params(7.5, 1.34972, 0.265038, 1.80698, bulk_density=965.0)
    (rec,) = Runner(here, RunCache(tmp_path)).run([(wanted, set(), "t")])
    assert here.calls == [] and rec.params.ced == 3.18372


def test_one_entry_never_stands_for_two_runs(tmp_path):
    made = make_params(7.5, 4.0, 0.265038, 1.80698, bulk_density=965.0)
    _seed_cache(tmp_path, made, Counting())
    here = Counting()
    runner = Runner(here, RunCache(tmp_path))
    a = make_params(7.5, 3.0, 0.265038, 1.80698, bulk_density=965.0)
    b = make_params(7.5, 5.0, 0.265038, 1.80698, bulk_density=965.0)
    (ra,) = runner.run([(a, set(), "t")])
    assert here.calls == [] and ra.params == made  # the entry stands for the first
    assert runner.stand_ins == {run_key(made, here.identity()): ra.key}
    (rb,) = runner.run([(b, set(), "t")])
    assert here.calls == [b] and rb.params == b and not rb.cached  # the second is run
    # ... and a new runner (a resumed calibration) gets the same two records
    again = Counting()
    r2 = Runner(again, RunCache(tmp_path))
    got = r2.run([(a, set(), "t"), (b, set(), "t")])
    assert again.calls == [] and [r.params.ced for r in got] == [4.0, 5.0]
