"""Rendering the LAMMPS decks from ``templates/*.in``.

The templates are plain LAMMPS input. Python fills only ``@name``
placeholders (``string.Template`` with ``@`` as delimiter, so LAMMPS' own
``${var}`` stays untouched): a header block of ``variable`` definitions with
the run's numbers, the cohesion pair style lines and the optional dumps.
Everything else a reader sees is the deck that runs.
"""

from __future__ import annotations

import hashlib
import math
import string
from importlib import resources

import numpy as np

from .config import NEIGHBOR_STYLES

TEMPLATES = ("fill.in", "run.in", "stage.in", "precision.in", "contact.in")


class DeckTemplate(string.Template):
    delimiter = "@"


def template_text(name: str) -> str:
    return resources.files(__package__).joinpath("templates", name).read_text()


def templates_hash() -> str:
    """sha256 (16 hex digits) over all deck templates."""
    h = hashlib.sha256()
    for name in TEMPLATES:
        h.update(name.encode())
        h.update(template_text(name).encode())
    return h.hexdigest()[:16]


def code_hash() -> str:
    """sha256 (16 hex digits) over the model's Python modules, templates and defaults,
    so that a change in how decks are built also changes the cache keys."""
    h = hashlib.sha256()
    root = resources.files(__package__)
    names = sorted(p.name for p in root.iterdir() if p.name.endswith((".py", ".toml")))
    for name in names:
        h.update(name.encode())
        h.update(root.joinpath(name).read_bytes())
    h.update(templates_hash().encode())
    return h.hexdigest()[:16]


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return f"{float(v):.10g}"
    return str(v)


COMMENTS = {
    "E": "Young's modulus [Pa]",
    "nu": "Poisson ratio",
    "e_rest": "coefficient of restitution",
    "mu_pp": "sliding friction sand-sand",
    "mu_pw": "sliding friction sand-wall and sand-impeller",
    "mu_roll": "rolling friction (EPSD2 mu_r)",
    "k_roll": "rolling stiffness = 8 G* sqrt(R* delta) [N/m]",
    "CED": "SJKR2 cohesion energy density [J/m^3] (for r = sand.ced_reference_radius)",
    "ced_scale": "CED factor r / r_ref that keeps the Bond number [1]",
    "R_drum": "drum radius [m]",
    "skin": "neighbour skin [m]",
    "dt": "time step [s]",
    "T_stall": "motor stall torque [N m]",
    "w0": "motor free speed 2 pi/period [rad/s]",
    "c_fric": "bearing friction [N m s/rad]",
    "k_hold": "holding damper against backward rotation [N m s/rad]",
    "sample": "steps per time-series sample",
    "batch": "steps per batch of the steady-state rule",
    "W": "batches per window",
    "k_se": "window means must agree within k_se standard errors",
    "rtol": "... or within this fraction",
    "atol": "... or within this many rpm",
    "se_target": "precision on demand: once steady, run on until the rpm's error <= this (0: off)",
    "se_inflation": "factor on the batch-means error for correlated batches [1]",
    "t_check": "earliest stop [s] (stage time)",
    "stage": "stage of the lab's protocol (one drive)",
    "state_out": "end state of this stage (write_restart)",
    "n_max": "maximum number of steps",
    "n_sand": "sand spheres",
    "seed": "random seed of the insertion",
    "d_sand": "sand sphere diameter [m]",
    "rho_sand": "sand particle density = bulk density / packing fraction [kg/m^3]",
    "rho_imp": "impeller sphere density giving the real moment of inertia [kg/m^3]",
    "settle_speed": "settled below this rms speed [m/s]",
}


def header(values: dict[str, object], comments: dict[str, str] | None = None) -> str:
    """``variable`` lines: numbers as ``equal``, strings as ``string``."""
    comments = COMMENTS if comments is None else comments
    lines = ["# ---- parameters of this run (rendered by sandcal) ----"]
    width = max(len(k) for k in values)
    for k, v in values.items():
        style = "string" if isinstance(v, str) else "equal"
        c = f"  # {comments[k]}" if k in comments else ""
        lines.append(f"variable        {k:<{width}} {style} {_fmt(v)}{c}")
    return "\n".join(lines)


def stages_block(stages: list[dict[str, object]], stage_file: str = "stage.in") -> str:
    """``@stages`` of ``run.in``: per stage, its ``variable`` lines and ``include stage.in``.

    Parameters
    ----------
    stages : list of dict
        In order, one per stage: ``stage``, ``T_stall`` [N m], ``w0`` [rad/s],
        ``t_check`` [s], ``n_max`` [steps], ``state_out`` (path of its end
        state) and, for the comment only, ``period`` [s] and ``warm`` (bool).
    stage_file : str
        The included stage deck.
    """
    blocks = []
    n = len(stages)
    for st in stages:
        start = "warm: from the end of the stage before" if st["warm"] else "from rest"
        if st["warm"] and st["stage"] == 1:
            start = "warm: from the saved end state ${bed_file}"
        values = {k: st[k] for k in ("stage", "T_stall", "w0", "t_check", "n_max", "state_out")}
        blocks.append(
            f"# ==== stage {st['stage']} of {n}: period {_fmt(st['period'])} s, "
            f"T_stall {_fmt(st['T_stall'])} N m ({start}) ====\n"
            + header(values).split("\n", 1)[1]
            + f"\ninclude         {stage_file}"
        )
    return "\n\n".join(blocks)


def rigid_infile(body: dict[str, float], lz: float = 0.0) -> str:
    """``fix rigid ... infile`` text for the impeller, body 1: the mass and
    centre of mass of *body* (:func:`sandcal.dem.config.impeller_body`), its
    ``izz`` about the shaft, ``ixx = iyy`` the larger of the two others (at
    least ``izz``), no products of inertia, at rest but for the angular
    momentum *lz* about the shaft [kg m^2/s]. With equal x and y moments and no
    x or y torque the body turns about the shaft and cannot tilt."""
    perp = max(body["ixx"], body["iyy"], body["izz"])
    vals = [body["mass"], 0.0, 0.0, body["zcm"], perp, perp, body["izz"]]
    vals += [0.0] * 6 + [0.0, 0.0, lz]
    row = " ".join(_fmt(float(v)) for v in vals)
    return (
        "# sandcal: the impeller as one rigid body turning about the shaft (fix rigid infile)\n"
        f"1\n1 {row} 0 0 0\n"
    )


def render(name: str, **blocks: str) -> str:
    """Fill the ``@placeholders`` of template *name* with *blocks*."""
    return DeckTemplate(template_text(name)).substitute(blocks)


def pair_blocks(table_file: str, cutoff: float, cohesive: bool = True) -> dict[str, str]:
    """``@pair_style`` and ``@pair_cohesion`` lines: granular plus the SJKR2 overlay.

    The cohesion table is written for CED = 1 J/m^3 (SJKR2 is linear in CED)
    and scaled by the deck's variable ``CED_sjkr = CED * ced_scale`` through
    ``pair_style hybrid/scaled``, so the ``CED`` variable in the deck is the
    live one: edit it and rerun, and the cohesion changes.

    ``cohesive=False`` (a run or fill at CED = 0) gives plain ``pair_style
    granular`` without the table: the same forces to the last bit (the table
    adds exact zeros), without the cost of the table pair style and its own
    neighbour list (a quarter to a third of a moist ``r3mm`` run's time,
    ``benchmarks/bench_deck_state.py``).
    """
    if not cohesive:
        return {
            "pair_style": (
                "# CED = 0: no cohesion, plain granular (no SJKR2 table, docs/model.md)\n"
                "pair_style      granular"
            ),
            "pair_cohesion": "",
            "gran": "",
        }
    return {
        "pair_style": (
            "variable        CED_sjkr equal v_CED*v_ced_scale  # SJKR2 CED at this sphere size\n"
            "pair_style      hybrid/scaled 1.0 granular v_CED_sjkr table linear 2000"
        ),
        "pair_cohesion": f"pair_coeff      1 1 table {table_file} SJKR2 {_fmt(cutoff)}",
        "gran": "granular ",
    }


def atoms_block(stable_contacts: bool) -> str:
    """``atom_modify`` (and ``newton``) lines of the fill and run decks.

    ``stable_contacts``: each contact keeps one owner for its whole life
    (``newton off`` and no atom sorting: on one MPI rank the pair belongs to
    the sphere of the lower index). With ``newton on`` a pair's owner changes
    whenever a neighbour-list build finds it from the other sphere (the
    spheres change bins, or the atoms are sorted), and LAMMPS then hands the
    contact's history over with the sign of every component flipped. That is
    right for the tangential spring, but not for the SDS rolling spring: the
    rolling velocity R (w_i - w_j) x n is the same seen from either sphere, so
    at each hand-over the rolling resistance torque is reversed. How often that
    happens depends on the bins, so the steady rpm depended on the neighbour
    style. With stable contacts the run is the same to the bit in ``bin`` and
    ``multi`` style (tests/test_dem.py); on one rank it costs 9 % of a moist
    ``r3mm`` run and nothing of a dry one (``benchmarks/bench_deck_state.py``).
    """
    if not stable_contacts:
        return "atom_modify     map array"
    return "atom_modify     map array sort 0 0.0   # a contact keeps its owner\nnewton          off"


def sort_once_block(sort: bool) -> str:
    """Lines of the fill deck that sort the settled bed by position, once
    (``fill.sort_bed``; only with stable contacts, whose decks never sort).

    ``create_atoms random`` stores the spheres in random order in memory, so
    the pair loop of every run on an unsorted bed reads each sphere's
    neighbours from scattered addresses: on a 48,000-sphere ``r3mm`` bed the
    first 1000 steps were 2.1 times faster once the bed was sorted, and a
    whole ``r3mm`` run to steady 1.7 times (the gain fades as the paddle stirs
    the bed out of order), while the 2,600
    spheres of a ``fast`` bed fit in a core's cache and gain nothing
    (``benchmarks/sorted_bed.md``). The fill sorts the bed after it has
    settled and before it is saved; the order then stays fixed in every run,
    so no contact changes owner there. The sort itself hands the history of
    the contacts whose owner it changes over once (the rolling spring
    reversed, :func:`atoms_block`), a small disturbance of a settled bed:
    0.7 um of mean sphere height and 0.14 % of rms speed 0.05 s later.

    It also mixes the impeller's spheres, created first, among the sand's, so
    a sand sphere may own pairs with impeller spheres; ``multi`` lists then put
    such a sphere's sand partners before its impeller partners and ``bin``
    lists do not, and the forces on it are summed in another order: a run on a
    sorted bed is the same with either list style only to round-off, not to
    the bit (tests/test_dem.py). Decks without stable contacts sort every
    1000 steps anyway.
    """
    if not sort:
        return ""
    return (
        "# sort the settled bed by position once (fill.sort_bed, docs/model.md)\n"
        "atom_modify     sort 1 0.0\n"
        "run             0 post no\n"
        "atom_modify     sort 0 0.0"
    )


def neighbor_block(style: str) -> str:
    """``neighbor`` and ``neigh_modify`` lines.

    ``multi`` bins the sand (type 1) and the impeller (type 2) as two
    collections, each with its own cutoff: the shaft's 10 mm spheres set the
    cutoff of one list in ``bin`` style, so with 3 mm sand every build there
    tested some 20 times too many candidate pairs (``benchmarks/bench_deck_state.py``). The
    pairs found are the same; only their order in the list differs.
    """
    if style not in NEIGHBOR_STYLES:
        raise ValueError(f"numerics.neighbor must be one of {NEIGHBOR_STYLES}, not {style!r}")
    if style == "bin":
        return (
            "neighbor        ${skin} bin\n"
            "neigh_modify    delay 0 every 1 check yes exclude type 2 2"
        )
    return (
        "neighbor        ${skin} multi\n"
        "neigh_modify    delay 0 every 1 check yes exclude type 2 2 collection/type 2 1 2"
    )


def contact_deck(radius: float, cohesive: bool, neighbor: str, reach: float = 0.0) -> str:
    """``contact.in`` for sand spheres of *radius* [m]: the contact model, the
    SJKR2 table where *cohesive* (its file is ``cohesion.table``, see
    :func:`cohesion_table`) and the neighbour lists in style *neighbor*.
    *reach* (``sand.cohesion_reach``) extends the table's cutoff past contact
    (:func:`cohesion_cutoff`)."""
    cutoff = cohesion_cutoff(radius, radius, reach)
    blocks = pair_blocks("cohesion.table", cutoff, cohesive=cohesive)
    blocks["neighbor"] = neighbor_block(neighbor)
    return render("contact.in", **blocks)


def cohesion_cutoff(r_i: float, r_j: float, reach: float = 0.0) -> float:
    """Where the cohesion between spheres r_i, r_j ends [m]: at contact,
    ``r_i + r_j``, plus the rupture distance ``reach * R`` with
    ``R = 2 r_i r_j / (r_i + r_j)`` (the end of the table and the pair cutoff)."""
    rc = r_i + r_j
    return rc + reach * (2.0 * r_i * r_j / rc)


def cohesion_table(
    ced: float, r_i: float, r_j: float, n: int = 2000, inner: float = 0.5, reach: float = 0.0
) -> str:
    """``pair_style table`` file of SJKR2 cohesion between spheres r_i, r_j.

    ``F(r) = -CED * 2 pi * R * (r_i + r_j - r)`` with ``R = 2 r_i r_j / (r_i + r_j)``
    (attractive, LAMMPS sign convention: positive repels) and ``E(r) = -CED pi R
    (r_i + r_j - r)^2`` for ``inner (r_i + r_j) <= r <= r_i + r_j``; zero beyond
    contact. The force is linear in r, so the table's linear interpolation is exact.

    *reach* > 0 (``sand.cohesion_reach``, not the study's model) lets the
    cohesion act before contact, as a liquid bridge does up to its rupture
    distance ``s_c = reach * R``: the same linear law with the overlap counted
    from ``r_i + r_j + s_c``, ``F(r) = -CED 2 pi R (r_i + r_j + s_c - r)`` for
    ``r <= r_i + r_j + s_c``, so at contact the spheres already pull with
    ``CED 2 pi R s_c`` and the force falls to zero at the rupture distance.
    ``reach = 0`` is SJKR2 exactly (the same table to the byte).

    Parameters
    ----------
    ced : float
        Cohesion energy density [J/m^3].
    r_i, r_j : float
        Sphere radii [m].
    n : int
        Table points.
    inner : float
        Inner cutoff as a fraction of the contact distance.
    """
    if reach < 0:
        raise ValueError(f"cohesion reach must be >= 0, not {reach}")
    rc = r_i + r_j
    reff = 2.0 * r_i * r_j / rc
    r_end = cohesion_cutoff(r_i, r_j, reach)
    r = np.linspace(inner * rc, r_end, n)
    delta = r_end - r
    force = -ced * 2.0 * math.pi * reff * delta
    energy = -ced * math.pi * reff * delta**2
    lines = [
        "# SJKR2 cohesion (LIGGGHTS cohesion_model_sjkr2): F = -CED 2 pi R delta",
        f"# CED = {ced:.10g} J/m^3, r_i = {r_i:.10g} m, r_j = {r_j:.10g} m, R = {reff:.10g} m",
    ]
    if reach > 0:
        lines.append(
            f"# reach {reach:.10g} R: delta counted from r = {r_end:.10g} m "
            "(acts before contact, sand.cohesion_reach)"
        )
    lines += [
        "",
        "SJKR2",
        f"N {n} R {_fmt(r[0])} {_fmt(r_end)}",
        "",
    ]
    lines += [f"{i + 1} {r[i]:.12e} {energy[i]:.12e} {force[i]:.12e}" for i in range(n)]
    return "\n".join(lines) + "\n"


def impeller_include(spheres: np.ndarray) -> str:
    """LAMMPS commands that create the impeller spheres (type 2, IDs 1..n)."""
    lines = [f"# impeller: {len(spheres)} overlapping spheres (x y z in m), type 2"]
    for x, y, z, _ in spheres:
        lines.append(f"create_atoms 2 single {x:.9g} {y:.9g} {z:.9g} units box")
    start = 0
    radii = spheres[:, 3]
    for i in range(1, len(radii) + 1):
        if i == len(radii) or radii[i] != radii[start]:
            lines.append(f"set atom {start + 1}*{i} diameter {2 * radii[start]:.9g}")
            start = i
    return "\n".join(lines) + "\n"


def freeze_block(z_freeze: float | None) -> str:
    """Group ``mobile``: the sand that is integrated; below *z_freeze* [m] the sand is frozen.

    Frozen spheres keep their place, are not integrated and have no contacts
    with each other (``neigh_modify exclude group``); mobile sand and the
    impeller still touch them. ``None``: nothing is frozen.
    """
    if z_freeze is None:
        return "group           mobile union sand   # nothing frozen (numerics.freeze_depth = 0)"
    return (
        "# ---- a lighter bed: sand deep below the paddle does not move -------------\n"
        f"region          deep block INF INF INF INF INF {_fmt(z_freeze)} units box\n"
        "group           deep region deep\n"
        "group           frozen intersect deep sand\n"
        "group           mobile subtract sand frozen\n"
        "velocity        frozen set 0.0 0.0 0.0\n"
        "neigh_modify    exclude group frozen frozen"
    )


def dumps_block(every: int) -> str:
    """Particle and impeller dumps (LAMMPS text dumps, read by OVITO and ParaView)."""
    if every <= 0:
        return "# dumps off (numerics.dump_every = 0)"
    return (
        f"shell           mkdir dump\n"
        f"dump            d_sand sand custom {every} dump/sand.*.lammpstrj "
        "id type radius x y z vx vy vz\n"
        f"dump            d_imp impeller custom {every} dump/impeller.*.lammpstrj "
        "id type radius x y z fx fy fz"
    )


#: ``dump image`` keywords of the snapshot pictures: atoms coloured by type (sand
#: tan, impeller red) at their own diameter, seen from 35 degrees above the
#: horizon (55 from the vertical), across the paddle; the sand in front of the
#: paddle's vertical plane is left out (``thresh``), so the paddle shows inside
#: the bed. ``center s 0.5 0.5 0.3`` and ``zoom 2.6`` frame the drum's lower part.
IMAGE_ARGS = (
    "type diameter view 55 v_img_phi center s 0.5 0.5 0.3 zoom 2.6 size 960 540 "
    "box no 0.0 ssao yes 4539 0.6"
)
IMAGE_MODIFY = "acolor 1 tan acolor 2 red backcolor white thresh v_img_show > 0.5"


def image_blocks(every: int, final: bool) -> dict[str, str]:
    """``@images`` (before the run: a picture every *every* steps, ``image/snap.*.jpg``)
    and ``@snapshot`` (after the run: ``snapshot.jpg``) of LAMMPS ``dump image``.

    Both are comments when off (``numerics.image_every = 0``, ``image_final = false``).
    The view turns with the paddle: its azimuth follows impeller sphere 1 (a tip).
    """
    if every <= 0 and not final:
        return {
            "images": "# snapshot pictures off (numerics.image_every = 0)",
            "snapshot": "# no final snapshot (numerics.image_final = false)",
        }
    lines = [
        "# ---- snapshot pictures of the bed and the paddle (LAMMPS dump image, JPEG) ----",
        "# camera across the paddle (azimuth from the tip sphere, atom 1); sand on the",
        "# camera's side of the paddle's vertical plane is not drawn",
        "variable        img_a equal atan2(y[1],x[1])",
        "variable        img_phi equal v_img_a*180.0/PI+90.0",
        'variable        img_show atom "(type==2)||(y*cos(v_img_a)-x*sin(v_img_a)<0.0)"',
    ]
    if every > 0:
        lines += [
            "shell           mkdir image",
            f"dump            d_img all image {every} image/snap.*.jpg {IMAGE_ARGS}",
            f"dump_modify     d_img {IMAGE_MODIFY}",
        ]
    snapshot = "# no final snapshot (numerics.image_final = false)"
    if final or every > 0:
        snapshot = f"write_dump      all image snapshot.jpg {IMAGE_ARGS} modify {IMAGE_MODIFY}"
    return {"images": "\n".join(lines), "snapshot": snapshot}
