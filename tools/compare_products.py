"""Compare the netCDF products of two processed folders (before/after a change).

    python tools/compare_products.py OLD_PROCESSED NEW_PROCESSED

Each of experiments.nc, trendlines.nc and calibration.nc must hold the same
variables, coordinates and values (``xarray.testing.assert_identical``), except:

* global attributes that record when and how a file was made
  (``created``, ``sandcal_version``, ``command``, the wall times, and in
  trendlines.nc the sha256 of experiments.nc, which holds its own ``created``);
* attributes a variable gains in NEW (``--allow-added units,long_name``, the
  default): every attribute of OLD must be in NEW with the same value.

Exits 0 when the products agree, 1 otherwise, and says what differs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import xarray as xr

PRODUCTS = ("experiments.nc", "trendlines.nc", "calibration.nc")
VOLATILE = {
    "created",
    "sandcal_version",
    "command",
    "simulation_wall_s",
    "calibration_wall_s",
}
#: per product: the sha256 of an input product, which itself carries ``created``
VOLATILE_IN = {"trendlines.nc": {"source_sha256"}}


def _strip(ds: xr.Dataset, keep_attrs: dict[str, dict], product: str) -> xr.Dataset:
    ds = ds.copy()
    volatile = VOLATILE | VOLATILE_IN.get(product, set())
    ds.attrs = {k: v for k, v in ds.attrs.items() if k not in volatile}
    for name in ds.variables:
        ds[name].attrs = dict(keep_attrs.get(name, ds[name].attrs))
    return ds


def compare(old: Path, new: Path, allow_added: set[str]) -> list[str]:
    """The differences between the products of two processed folders."""
    problems = []
    for product in PRODUCTS:
        with xr.open_dataset(old / product) as a, xr.open_dataset(new / product) as b:
            a, b = a.load(), b.load()
        # attributes: OLD's must be kept as they were; NEW may add only allow_added
        for name in a.variables:
            if name not in b.variables:
                continue
            oa, na = a[name].attrs, b[name].attrs
            for k, v in oa.items():
                if k not in na or str(na[k]) != str(v):
                    problems.append(f"{product}: {name}: attribute {k!r} {v!r} -> {na.get(k)!r}")
            extra = set(na) - set(oa) - allow_added
            if extra:
                problems.append(f"{product}: {name}: new attributes {sorted(extra)}")
        try:
            xr.testing.assert_identical(
                _strip(a, {n: a[n].attrs for n in a.variables}, product),
                _strip(b, {n: a[n].attrs for n in b.variables if n in a.variables}, product),
            )
        except AssertionError as exc:
            problems.append(f"{product}: {exc}")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--allow-added", default="units,long_name")
    args = ap.parse_args(argv)
    problems = compare(args.old, args.new, set(filter(None, args.allow_added.split(","))))
    for p in problems:
        print(p)
    print(f"{len(PRODUCTS)} products compared: " + ("identical" if not problems else "DIFFER"))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
