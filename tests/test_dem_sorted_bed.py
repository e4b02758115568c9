"""A bed sorted by position (``fill.sort_bed``, smoke preset, LAMMPS): its
order in memory, and what the order does to the neighbour lists of the two
list styles (``deck.sort_once_block``, benchmarks/sorted_bed.md)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from sandcal.dem import Simulator, deck, engine
from sandcal.dem import config as cf
from sandcal.seam import SimParams

pytestmark = pytest.mark.lammps

BED = SimParams(10.0, 5000.0, 0.2, 3.0, seed=5)  # moist: the SJKR2 table is in the lists too


def _bed(tmp_path, beds, sort: bool) -> Path:
    sim = Simulator("smoke", config={"fill": {"sort_bed": sort}}, workdir=tmp_path, bed_cache=beds)
    path, _ = sim.ensure_bed(BED)
    return path


def _lammps(folder: Path, bed: Path, body: str, style: str = "multi") -> Path:
    """Read *bed* with its fill's parameters and the contact model, then *body*."""
    folder.mkdir()
    fill = (bed.parent / "fill.in").read_text().splitlines()
    variables = "\n".join(ln for ln in fill if ln.startswith("variable") and "equal" in ln[:40])
    r = cf.resolve("smoke")["sand"]["radius"]
    (folder / "contact.in").write_text(deck.contact_deck(r, True, style))
    (folder / "cohesion.table").write_text(deck.cohesion_table(1.0, r, r))
    (folder / "in.lmp").write_text(
        f"{variables}\nunits si\natom_style sphere\n{deck.atoms_block(True)}\n"
        f"boundary f f fm\nread_restart {bed}\ninclude contact.in\ncomm_modify vel yes\n{body}\n"
    )
    done = engine.run_lammps("in.lmp", folder, timeout_s=120)
    assert done.returncode == 0, "\n".join(done.tail)
    return folder


def _memory_order(tmp_path: Path, bed: Path) -> np.ndarray:
    """Rows (id, type, x, y, z) of *bed* in the order LAMMPS holds them (one rank)."""
    out = _lammps(tmp_path, bed, "write_dump all custom order.txt id type x y z modify sort off")
    return np.loadtxt(out / "order.txt", skiprows=9)


def _pairs(tmp_path: Path, bed: Path, style: str) -> np.ndarray:
    """(owner id, partner id) of every pair, in the order of the *style* half list."""
    out = _lammps(
        tmp_path,
        bed,
        "run 0 post no\ncompute pl all property/local patom1 patom2\n"
        "dump d all local 1 pairs.txt c_pl[1] c_pl[2]\ndump_modify d sort off\nrun 0 post no",
        style,
    )
    return np.loadtxt(out / "pairs.txt", skiprows=9, ndmin=2).astype(int)


def test_a_sorted_bed_is_stored_in_spatial_order_and_a_default_one_in_creation_order(
    tmp_path, beds
):
    """With ``fill.sort_bed`` the fill sorts the settled bed before saving it:
    touching spheres then lie close in memory. The default fill keeps
    creation order: the impeller's spheres first, then the sand in random
    order (``create_atoms random``), where a sphere's partner lies within w
    places of it with probability about 2w/N."""
    from scipy.spatial import cKDTree

    r = cf.resolve("smoke")["sand"]["radius"]
    rows = {}
    for sort in (False, True):
        path = _bed(tmp_path / f"sim{sort}", beds, sort)
        fill = (path.parent / "fill.in").read_text()
        assert ("atom_modify     sort 1 0.0" in fill) is sort
        if sort:
            assert fill.index("label           settled") < fill.index("atom_modify     sort 1 0.0")
            assert fill.index("atom_modify     sort 0 0.0") < fill.index("write_restart")
        rows[sort] = _memory_order(tmp_path / f"order{sort}", path)
    w = 20

    def near(points):  # the fraction of touching pairs at most w places apart
        pairs = cKDTree(points).query_pairs(2.2 * r, output_type="ndarray")
        assert len(pairs) > len(points)  # a packed bed: more contacts than spheres
        return np.mean(np.abs(pairs[:, 0] - pairs[:, 1]) <= w)

    plain, ordered = rows[False], rows[True]
    n_imp = int((plain[:, 1] == 2).sum())
    assert n_imp > 50 and np.all(plain[:n_imp, 1] == 2)  # the impeller first
    assert not np.all(ordered[:n_imp, 1] == 2)  # the sort mixes it in
    sand = plain[plain[:, 1] == 1][:, 2:5]
    n = len(sand)
    assert near(sand) == pytest.approx(2 * w / n, rel=0.3)
    shuffled = near(np.random.default_rng(0).permutation(sand))
    assert shuffled == pytest.approx(2 * w / n, rel=0.3)
    assert near(ordered[ordered[:, 1] == 1][:, 2:5]) > 4 * shuffled


def test_list_styles_order_pairs_alike_except_where_a_sorted_bed_mixes_sand_and_impeller(
    tmp_path, beds
):
    """Why a run on a sorted bed is the same with ``multi`` and ``bin`` lists
    only to round-off: both styles find the same pairs with the same owners
    (the lower index, newton off). On a bed in creation order their lists are
    also in the same order, so the forces are summed in the same order and the
    runs agree to the bit (test_dem.py). On a sorted bed some sand spheres own
    pairs with impeller spheres; ``multi`` lists a sphere's sand partners (its
    own collection) before its impeller partners, ``bin`` goes bin by bin, so
    those spheres, and only those, have their partners in another order."""
    ids_type = {}
    for sort in (False, True):
        path = _bed(tmp_path / f"sim{sort}", beds, sort)
        rows = _memory_order(tmp_path / f"order{sort}", path)
        types = dict(zip(rows[:, 0].astype(int), rows[:, 1].astype(int), strict=True))
        lists = {}
        for style in ("multi", "bin"):
            pairs = _pairs(tmp_path / f"{style}{sort}", path, style)
            per = defaultdict(list)
            for i, j in pairs:
                per[i].append(j)
            lists[style] = per
        multi, binned = lists["multi"], lists["bin"]
        assert sum(map(len, multi.values())) > len(types)  # a packed bed
        assert {i: sorted(v) for i, v in multi.items()} == {i: sorted(v) for i, v in binned.items()}
        differ = [i for i in multi if multi[i] != binned[i]]
        ids_type[sort] = (differ, multi, types)
    assert ids_type[False][0] == []
    differ, multi, types = ids_type[True]
    assert differ  # this bed has such spheres (4 of 639 owners at the time of writing)
    for i in differ:
        partner_types = [types[j] for j in multi[i]]
        assert types[i] == 1 and 1 in partner_types and 2 in partner_types
        assert partner_types == sorted(partner_types)  # multi: sand partners first
