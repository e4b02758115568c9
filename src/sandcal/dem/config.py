"""Configuration of the DEM model: defaults, presets and derived quantities.

All physical defaults live in ``defaults.toml`` next to this module. A preset
(``report``, ``fast``, ``smoke``) overrides some keys; a user configuration
(a TOML file or a nested dict) overrides both. :func:`resolve` returns the
merged, validated dict; :func:`derived` computes what the decks need from it
(time step, particle mass, impeller density...).
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import InputError

log = logging.getLogger(__name__)

PRESETS = ("r3mm", "fast", "smoke")
#: old preset names, still accepted: ``report`` was the study's 3 mm spheres
PRESET_ALIASES = {"report": "r3mm"}
_DEFAULTS_FILE = "defaults.toml"


def load_defaults() -> dict:
    """The packaged ``defaults.toml`` as a dict."""
    text = resources.files(__package__).joinpath(_DEFAULTS_FILE).read_text()
    return tomllib.loads(text)


def _merge(base: dict, over: dict, *, source: str, prefix: str = "") -> dict:
    """Recursively merge *over* into a copy of *base*; unknown keys are errors."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        name = f"{prefix}{key}"
        if key not in out:
            raise InputError(f"unknown configuration key '{name}'", file=source, value=value)
        if isinstance(out[key], dict):
            if not isinstance(value, dict):
                raise InputError(f"'{name}' must be a table", file=source, value=value)
            out[key] = _merge(out[key], value, source=source, prefix=f"{name}.")
        else:
            if isinstance(out[key], bool) != isinstance(value, bool) or not isinstance(
                value, type(out[key]) | int | float
            ):
                raise InputError(f"'{name}' has the wrong type", file=source, value=value)
            out[key] = type(out[key])(value)
    return out


def _expand_dotted(d: dict) -> dict:
    """tomllib already nests dotted keys; kept for dicts given in Python."""
    out: dict = {}
    for key, value in d.items():
        parts = key.split(".")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = _expand_dotted(value) if isinstance(value, dict) else value
    return out


def resolve(preset: str = "fast", config: dict | str | Path | None = None) -> dict:
    """Merged configuration: defaults, then the preset, then *config*.

    Parameters
    ----------
    preset : str
        One of :data:`PRESETS`.
    config : dict, str, Path or None
        User overrides, as a nested dict or the path of a TOML file.

    Returns
    -------
    dict
        The resolved configuration with key ``preset`` added.
    """
    if preset in PRESET_ALIASES:
        log.warning("preset '%s' is now called '%s'", preset, PRESET_ALIASES[preset])
        preset = PRESET_ALIASES[preset]
    defaults = load_defaults()
    presets = defaults.pop("presets")
    if preset not in presets:
        raise InputError(f"unknown preset '{preset}', expected one of {PRESETS}", value=preset)
    cfg = _merge(defaults, _expand_dotted(presets[preset]), source=f"preset {preset}")
    if config is not None:
        source = "config"
        if isinstance(config, str | Path):
            source = str(config)
            try:
                config = tomllib.loads(Path(config).read_text())
            except FileNotFoundError:
                raise InputError("configuration file not found", file=source) from None
            except tomllib.TOMLDecodeError as exc:
                raise InputError(f"not valid TOML: {exc}", file=source) from None
        cfg = _merge(cfg, _expand_dotted(config), source=source)
    _validate(cfg)
    cfg["preset"] = preset
    return cfg


#: the values of ``numerics.neighbor`` (:func:`sandcal.dem.deck.neighbor_block`)
NEIGHBOR_STYLES = ("multi", "bin")


def _validate(cfg: dict) -> None:
    positive = [
        ("sand", "radius"),
        ("sand", "density"),
        ("sand", "packing_fraction"),
        ("sand", "ced_reference_radius"),
        ("sand", "youngs_modulus"),
        ("drum", "diameter"),
        ("impeller", "width"),
        ("impeller", "blade_height"),
        ("impeller", "sphere_radius"),
        ("steady", "batch"),
        ("steady", "t_max"),
        ("numerics", "dt_fraction"),
    ]
    for sec, key in positive:
        if not cfg[sec][key] > 0:
            raise InputError(f"'{sec}.{key}' must be positive", value=cfg[sec][key])
    if not 0 <= cfg["sand"]["cohesion_reach"] <= 0.5:
        raise InputError(
            "'sand.cohesion_reach' must be in [0, 0.5]", value=cfg["sand"]["cohesion_reach"]
        )
    if cfg["sand"]["bulk_density"] < 0:
        raise InputError("'sand.bulk_density' must be >= 0", value=cfg["sand"]["bulk_density"])
    if not 0 < cfg["sand"]["restitution"] <= 1:
        raise InputError("'sand.restitution' must be in (0, 1]", value=cfg["sand"]["restitution"])
    if cfg["impeller"]["width"] >= cfg["drum"]["diameter"]:
        raise InputError("the paddle is wider than the drum", value=cfg["impeller"]["width"])
    if cfg["numerics"]["neighbor"] not in NEIGHBOR_STYLES:
        raise InputError(
            '\'numerics.neighbor\' must be "multi" or "bin"', value=cfg["numerics"]["neighbor"]
        )
    if cfg["steady"]["se_target"] < 0:
        raise InputError("'steady.se_target' must be >= 0", value=cfg["steady"]["se_target"])
    if not cfg["steady"]["se_inflation"] >= 1:
        raise InputError("'steady.se_inflation' must be >= 1", value=cfg["steady"]["se_inflation"])
    if cfg["steady"]["window"] < 2:
        raise InputError("'steady.window' must be at least 2", value=cfg["steady"]["window"])


def config_hash(cfg: dict) -> str:
    """sha256 (16 hex digits) of the canonical JSON of *cfg*."""
    blob = json.dumps(cfg, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


# --- derived quantities ------------------------------------------------------


def rayleigh_time(radius: float, density: float, youngs_modulus: float, poisson: float) -> float:
    """Rayleigh time of a sphere [s].

    ``T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766)`` with ``G = E / (2 (1 + nu))``.
    """
    shear = youngs_modulus / (2.0 * (1.0 + poisson))
    return math.pi * radius * math.sqrt(density / shear) / (0.1631 * poisson + 0.8766)


def rolling_stiffness(
    radius: float, youngs_modulus: float, poisson: float, overlap: float
) -> float:
    """Constant rolling stiffness matching LIGGGHTS EPSD2 at one overlap [N/m].

    EPSD2 uses the tangential stiffness ``k_t = 8 G* sqrt(R* delta)`` with
    ``G* = G / (2 (2 - nu))`` and ``R* = R/2`` for two equal spheres.
    """
    shear = youngs_modulus / (2.0 * (1.0 + poisson))
    g_eff = shear / (2.0 * (2.0 - poisson))
    return 8.0 * g_eff * math.sqrt(0.5 * radius * overlap)


def bulk_density(cfg: dict, bulk: float = 0.0) -> float:
    """Bulk density of the bed [kg/m^3]: *bulk* if positive, else ``sand.bulk_density``,
    else (both 0) the solid density times the packing fraction."""
    s = cfg["sand"]
    if bulk > 0:
        return float(bulk)
    if s["bulk_density"] > 0:
        return float(s["bulk_density"])
    return s["density"] * s["packing_fraction"]


def particle_density(cfg: dict, bulk: float = 0.0) -> float:
    """Density of the sand spheres [kg/m^3]: ``rho_bulk / phi``.

    ``phi`` (``sand.packing_fraction``) is the packing fraction that this
    preset's fill produces in the drum (measured by
    ``benchmarks/bench_packing.py``), so a bed of mass m stands at the height
    ``m / (rho_bulk pi R^2)`` whatever the sphere size. With no bulk density
    at all (*bulk* and ``sand.bulk_density`` both 0) it is the solid density.
    """
    s = cfg["sand"]
    if bulk <= 0 and s["bulk_density"] <= 0:
        return float(s["density"])
    return bulk_density(cfg, bulk) / s["packing_fraction"]


def particle_mass(cfg: dict, bulk: float = 0.0) -> float:
    """Mass of one sand sphere [kg]."""
    r = cfg["sand"]["radius"]
    return particle_density(cfg, bulk) * 4.0 / 3.0 * math.pi * r**3


def n_particles(mass: float, cfg: dict, bulk: float = 0.0) -> int:
    """Number of spheres that make *mass* [kg]: ``round(m / m_particle)``."""
    return int(round(mass / particle_mass(cfg, bulk)))


def bed_depth(mass: float, cfg: dict, bulk: float = 0.0) -> float:
    """Depth of a level bed of *mass* [kg] in the drum, ``m / (rho_bulk pi R^2)`` [m]."""
    area = math.pi * (cfg["drum"]["diameter"] / 2.0) ** 2
    return mass / (bulk_density(cfg, bulk) * area)


def cohesion_scale(cfg: dict) -> float:
    """Factor on the CED in the deck, ``r / r_ref`` [1].

    SJKR2's force between equal spheres is ``F = 2 pi CED r delta``; under the
    same stress a Hertz overlap scales with r, so ``F ~ CED r^2`` while the
    weight goes as ``rho g r^3``: the Bond number ``F / W ~ CED / (rho g r)``.
    Scaling the deck's CED with ``r / sand.ced_reference_radius`` keeps the
    Bond number, so one CED means the same bed at every sphere size.
    """
    return cfg["sand"]["radius"] / cfg["sand"]["ced_reference_radius"]


def timestep(cfg: dict, dt_scale: float = 1.0) -> tuple[float, float]:
    """Time step [s] and its fraction of the Rayleigh time [1]."""
    s = cfg["sand"]
    t_r = rayleigh_time(s["radius"], s["density"], s["youngs_modulus"], s["poisson_ratio"])
    fixed = cfg["numerics"]["timestep"]
    dt = (fixed if fixed > 0 else cfg["numerics"]["dt_fraction"] * t_r) * dt_scale
    return dt, dt / t_r


def impeller_spheres(cfg: dict) -> np.ndarray:
    """Sphere centres and radii of the impeller, shape (n, 4): x, y, z, r [m].

    The paddle lies in the x-z plane, symmetric about the z axis, its bottom
    edge ``clearance`` above the floor: rows of overlapping spheres (spacing
    about one radius) fill ``width`` x ``blade_height``. The shaft is a column
    of spheres of the shaft's radius on the axis above the paddle.
    """
    imp = cfg["impeller"]
    r = imp["sphere_radius"]
    width, height = imp["width"], imp["blade_height"]
    nx = int(math.ceil((width - 2 * r) / r)) + 1
    xs = np.linspace(-width / 2 + r, width / 2 - r, nx)
    if height > 2 * r:
        nz = int(math.ceil((height - 2 * r) / r)) + 1
        zs = np.linspace(r, height - r, nz)
    else:
        zs = np.array([height / 2])
    zs = zs + imp["clearance"]
    gx, gz = np.meshgrid(xs, zs, indexing="ij")
    paddle = np.column_stack([gx.ravel(), np.zeros(gx.size), gz.ravel(), np.full(gx.size, r)])
    rs = imp["shaft_diameter"] / 2
    top = imp["clearance"] + height
    n_s = max(1, int(math.ceil(imp["shaft_length"] / rs)))
    zsh = top + rs * np.arange(1, n_s + 1)
    shaft = np.column_stack([np.zeros(n_s), np.zeros(n_s), zsh, np.full(n_s, rs)])
    return np.vstack([paddle, shaft])


def impeller_inertia(cfg: dict) -> float:
    """Moment of inertia of paddle, shaft and motor rotor about the axis [kg m^2]."""
    imp = cfg["impeller"]
    return imp["inertia_paddle"] + imp["inertia_shaft"] + imp["inertia_rotor"]


def impeller_body(spheres: np.ndarray, density: float) -> dict[str, float]:
    """Mass [kg], centre-of-mass height ``zcm`` [m] and moments of inertia
    [kg m^2] of the impeller's spheres of *density* about their centre of
    mass, as LAMMPS sums them (overlaps counted twice, ``2/5 m r^2`` per
    sphere): ``izz`` about the shaft, ``ixx`` across the paddle and ``iyy``
    along it. The paddle is symmetric about the shaft, so the products of
    inertia vanish."""
    x, y, z, r = spheres.T
    m = density * 4.0 / 3.0 * math.pi * r**3
    mass = float(m.sum())
    zcm = float((m * z).sum() / mass)
    own = 0.4 * m * r**2
    dz = z - zcm
    return {
        "mass": mass,
        "zcm": zcm,
        "ixx": float((m * (y**2 + dz**2) + own).sum()),
        "iyy": float((m * (x**2 + dz**2) + own).sum()),
        "izz": float((m * (x**2 + y**2) + own).sum()),
    }


def impeller_density(spheres: np.ndarray, inertia: float) -> float:
    """Density [kg/m^3] that gives the sphere assembly the moment of inertia *inertia*.

    ``I = rho * sum_i V_i (x_i^2 + y_i^2 + 2/5 r_i^2)``; overlapping volume is
    counted twice, which is why the density is set from the real inertia and
    not from the material.
    """
    x, y, _, r = spheres.T
    vol = 4.0 / 3.0 * math.pi * r**3
    return inertia / float(np.sum(vol * (x**2 + y**2 + 0.4 * r**2)))
