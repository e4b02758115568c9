"""Persistent cache of simulation results, one JSON file per run.

A run is keyed by the SHA-256 of its inputs: every field of
:class:`~sandcal.simulation.SimParams` plus the simulator's ``identity()``
(preset, geometry, engine version...). Each result is written atomically to
``<root>/<key>.json`` as soon as the run finishes, so a calibration that is
interrupted, re-run or extended repeats no finished run.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from datetime import UTC, datetime
from pathlib import Path

from .io.atomic import write_text_atomic
from .simulation import SimParams, SimResult

log = logging.getLogger(__name__)

CACHE_FORMAT = 1


def run_key(params: SimParams, identity: dict) -> str:
    """SHA-256 hex digest of a run's inputs (params and simulator identity)."""
    blob = json.dumps(
        {"params": params.as_dict(), "identity": identity, "format": CACHE_FORMAT},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def _clean(obj):
    """JSON-safe copy: NaN/inf become None."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def _result_from(d: dict) -> SimResult:
    fields = SimResult.__dataclass_fields__
    kw = {}
    for k, v in d.items():
        if k not in fields:
            continue
        if v is None and fields[k].type in ("float", float):
            v = float("nan")
        kw[k] = v
    return SimResult(**kw)


class RunCache:
    """Directory of cached simulation results.

    Parameters
    ----------
    root : path-like or None
        Folder of the JSON files (``processed/cache/runs``); ``None`` keeps the
        cache in memory only.
    """

    def __init__(self, root: str | os.PathLike | None):
        self.root = Path(root) if root is not None else None
        self._mem: dict[str, SimResult] = {}

    def path(self, key: str) -> Path:
        return self.root / f"{key}.json"

    def get(self, key: str) -> SimResult | None:
        """The cached result for *key*, or None."""
        if key in self._mem:
            return self._mem[key]
        if self.root is None:
            return None
        path = self.path(key)
        try:
            d = json.loads(path.read_text())
            res = _result_from(d["result"])
        except FileNotFoundError:
            return None
        except (ValueError, KeyError, TypeError) as exc:  # a torn or foreign file
            log.warning("ignoring unreadable cache entry %s (%s)", path, exc)
            return None
        self._mem[key] = res
        return res

    def put(self, key: str, params: SimParams, identity: dict, result: SimResult) -> None:
        """Store *result* under *key* (atomically, when on disk)."""
        self._mem[key] = result
        if self.root is None:
            return
        entry = {
            "key": key,
            "format": CACHE_FORMAT,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "params": params.as_dict(),
            "identity": identity,
            "result": result.as_dict(),
        }
        self.root.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.path(key), json.dumps(_clean(entry), indent=1, default=str))

    def __contains__(self, key: str) -> bool:
        return self.get(key) is not None

    def __len__(self) -> int:
        if self.root is None or not self.root.exists():
            return len(self._mem)
        return sum(1 for _ in self.root.glob("*.json"))
