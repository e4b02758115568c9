"""The provenance section: the files the page was built from, their attributes and
checksums, and the software versions."""

from __future__ import annotations

import json
import platform
from collections.abc import Mapping

import numpy as np

from ..kit import Section, esc, table


def provenance_section(datasets: Mapping, inputs: Mapping | None, versions: Mapping) -> Section:
    sec = Section("provenance", "Provenance")
    if inputs:
        sec.add(
            table(
                ["file", "sha256"],
                [[str(k), str(v)] for k, v in inputs.items()],
                caption="Processed files this page was built from",
            )
        )
    for label, ds in datasets.items():
        if ds is None:
            continue
        attrs = dict(ds.attrs)
        checksums = {k: attrs.pop(k) for k in list(attrs) if k.endswith("source_sha256")}
        rows = [[k, str(v)] for k, v in attrs.items() if not isinstance(v, np.ndarray)]
        if rows:
            sec.add(table(["attribute", "value"], rows, caption=f"{label}: attributes"))
        for key, sources in checksums.items():
            what = "" if key == "source_sha256" else f" ({key.removesuffix('_source_sha256')})"
            try:
                src = json.loads(sources) if isinstance(sources, str) else dict(sources)
            except (ValueError, TypeError):
                src = {"(unparsed)": str(sources)}
            sec.add(
                "<details><summary>"
                + esc(f"{label}: sha256 of its {len(src)} source files{what}")
                + "</summary>"
                + table(["file", "sha256"], [[str(k), str(v)] for k, v in src.items()])
                + "</details>"
            )
    sec.add(
        table(
            ["software", "version"],
            [[str(k), str(v)] for k, v in versions.items()],
            caption="Software that built this page",
        )
    )
    return sec


def environment_versions() -> dict[str, str]:
    """Versions of sandcal, Python and the libraries the pipeline uses.

    Read from the installed package metadata, so LAMMPS is not imported.
    """
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("sandcal", "numpy", "scipy", "xarray", "statsmodels", "matplotlib", "lammps"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out
