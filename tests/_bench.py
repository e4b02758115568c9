"""A script of ``benchmarks/`` loaded as a module, for the tests of its pure parts."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_bench(filename: str, name: str | None = None):
    """The module of ``benchmarks/<filename>``, registered in ``sys.modules``
    under *name* (default: the file's stem) while it is loaded, since
    dataclasses look their module up; :func:`unload` removes it."""
    name = name or Path(filename).stem
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / filename)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def unload(mod) -> None:
    """Remove a module of :func:`load_bench` from ``sys.modules``."""
    sys.modules.pop(mod.__name__, None)
