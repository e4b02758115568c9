"""The shape of the settled bed: a level fill, or sand poured over the middle
(``fill.pour_radius``; benchmarks/bench_bed_shape.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sandcal.dem.bed import pour_radius
from sandcal.seam import SimParams


def test_the_insertion_cloud_is_the_whole_drum_or_the_pour_radius():
    R, r = 0.2275, 0.003
    assert pour_radius(R, r, 0.0) == pytest.approx(R - 1.05 * r)
    assert pour_radius(R, r, 0.169) == 0.169
    assert pour_radius(R, r, 0.5) == pytest.approx(R - 1.05 * r)  # never past the wall
    with pytest.raises(ValueError, match="pour_radius"):
        pour_radius(R, r, -0.1)


def test_the_annulus_profile_of_a_level_layer_is_its_height(monkeypatch):
    # spheres of radius a on a square grid of pitch 2a, one layer: solid fraction
    # pi/6 of the cube each sits in; with phi = pi/6 every annulus reads 2a
    from _bench import ROOT, load_bench, unload

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    mod = load_bench("bench_bed_shape.py")
    try:
        a = 0.002
        g = np.arange(-0.25, 0.25, 2 * a)
        x, y = np.meshgrid(g, g)
        keep = np.hypot(x, y) < 0.2
        xyzr = np.column_stack([x[keep], y[keep], np.full(keep.sum(), a), np.full(keep.sum(), a)])
        h = mod.profile(xyzr, math.pi / 6, [0.0, 0.05, 0.1, 0.15, 0.2])
    finally:
        unload(mod)
    np.testing.assert_allclose(h, 2 * a, rtol=0.05)


@pytest.mark.lammps
def test_sand_poured_over_the_middle_settles_as_a_heap(tmp_path, beds, monkeypatch):
    """10 kg of smoke spheres: the level fill stands within 15 % of the same
    height across the drum; poured within 120 mm of the axis, the bed stands
    at least 15 % higher over the paddle's inner half than near the wall, with
    the same spheres."""
    from _bench import ROOT, load_bench, unload
    from sandcal.dem import Simulator

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    mod = load_bench("bench_bed_shape.py")
    try:
        edges = np.array(mod.EDGES_MM) / 1000.0
        shapes, counts = {}, {}
        for pour in (0.0, 0.12):
            sim = Simulator(
                "smoke", config={"fill": {"pour_radius": pour}}, workdir=tmp_path, bed_cache=beds
            )
            path, meta = sim.ensure_bed(SimParams(10.0, 0.0, 0.2, 3.0, seed=2))
            xyzr = mod.bed_xyzr(path)
            shapes[pour] = mod.profile(xyzr, sim.cfg["sand"]["packing_fraction"], edges)
            counts[pour] = (len(xyzr), meta["n_sand"])
            fill = (path.parent / "fill.in").read_text()
            assert "region          outer cylinder z" in fill
    finally:
        unload(mod)
    assert counts[0.0] == counts[0.12] and counts[0.0][0] == counts[0.0][1] > 500
    for pour, h in shapes.items():
        inner, outer = h[1:4].mean(), h[6:].mean()  # 30-110 mm; 160-227.5 mm
        if pour == 0.0:
            assert inner == pytest.approx(outer, rel=0.15)
        else:
            assert inner > 1.15 * outer
