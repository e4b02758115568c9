"""Running simulations: the run parameters, the run records, execution inline,
in a thread pool or on Dask, and the persistent run cache.

A run is keyed by the SHA-256 of its inputs: every field of
:class:`~sandcal.seam.SimParams` plus the simulator's ``identity()``
(preset, geometry, engine version...). Each result is written atomically to
``<root>/<key>.json`` as soon as the run finishes, so a calibration that is
interrupted, re-run or extended repeats no finished run.

Only results are kept: ``"ok"`` runs and the model's own failures. An
*interrupted* run (stopped from outside, see :class:`~sandcal.seam.SimResult`)
is never stored nor retried; the calibration stops (:class:`~sandcal.errors.Interrupted`)
and the next call runs it again.

Staged runs (the lab's protocol as one run, :meth:`Runner.run_chains`): a
chain of requests on one bed runs as one simulation when the simulator has
``run_stages``, else one call per stage from rest. Each stage is cached under
the key of its own :class:`~sandcal.seam.SimParams` with ``start`` = the end
state of the stage before (``extra["end_state"]``), so a later warm start
from that state is a cache hit, and a rerun of the chain is all cache hits.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

from ..errors import Interrupted
from ..io.atomic import write_text_atomic
from ..io.checksum import sha256_json
from ..seam import SimParams, SimResult

log = logging.getLogger(__name__)

CACHE_FORMAT = 1


def run_key(params: SimParams, identity: dict) -> str:
    """SHA-256 hex digest of a run's inputs (params and simulator identity)."""
    return sha256_json({"params": params.as_dict(), "identity": identity, "format": CACHE_FORMAT})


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
        self._index: dict[str, tuple[dict, dict]] | None = None  # key -> (params, identity)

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
        if res.interrupted:  # not a result (never written by put(); be safe)
            return None
        self._mem[key] = res
        return res

    def find(
        self, key: str, params: SimParams, identity: dict, exclude=()
    ) -> tuple[str, SimParams, SimResult] | None:
        """The cached ``(entry key, params, result)`` for a run: the entry of
        *key*, else the entry of the same run whose drive, CED and bulk density differ from
        *params* only in the last of their 6 significant digits, or whose CED
        differs by a few J/m^3 (:func:`near`; the closest such entry), with
        the parameters that entry was run at.

        The search solves its drive from earlier runs, and the last digit of
        that solve can differ from one machine or BLAS to another
        (3.89802 N m here, 3.89803 there). The DEM cannot tell the two
        apart (its bed-to-bed scatter is thousands of times larger), so such
        an entry is the same run; without this, a run cache made on one
        machine would not resume a calibration on another. An entry in
        *exclude* (one that already stands for another run) is not taken.
        """
        res = self.get(key)
        if res is not None:
            return key, params, res
        if self.root is None or not self.root.exists():
            return None
        want = params.as_dict()
        identity = _plain(identity)
        found = []
        for other, (p, ident) in self._entries().items():
            if other != key and other not in exclude and ident == identity:
                d = _distance(p, want)
                if d is not None:
                    found.append((d, other, p))
        for _, other, p in sorted(found, key=lambda f: f[0]):  # the closest first
            res = self.get(other)
            if res is not None:
                return other, SimParams(**p), res
        return None

    def _entries(self) -> dict[str, tuple[dict, dict]]:
        if self._index is None:
            self._index = {}
            for path in sorted(self.root.glob("*.json")):
                try:
                    d = json.loads(path.read_text())
                    self._index[d["key"]] = (d["params"], d["identity"])
                except (ValueError, KeyError, TypeError):
                    continue  # get() warns when such an entry is asked for
        return self._index

    def put(self, key: str, params: SimParams, identity: dict, result: SimResult) -> None:
        """Store *result* under *key* (atomically, when on disk).

        An interrupted result is not a result of the model and is not stored.
        """
        if result.interrupted:
            log.debug("not caching interrupted run %s (%s)", key, result.reason)
            return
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
        if self._index is not None:
            self._index[key] = (_plain(entry["params"]), _plain(identity))

    def __contains__(self, key: str) -> bool:
        return self.get(key) is not None

    def __len__(self) -> int:
        if self.root is None or not self.root.exists():
            return len(self._mem)
        return sum(1 for _ in self.root.glob("*.json"))


#: Parameters solved by the search, written with 6 significant digits
#: (:func:`make_params`): a cache entry may differ from a run in their last one.
SOLVED = ("ced", "period", "t_stall", "bulk_density")

#: Two runs whose CEDs differ by less than this are the same run
#: [J/m^3]: the search's solves put a CED the data do not fix at a few J/m^3,
#: with digits that differ between machines (1.35 here, 3.18 there), where
#: the DEM's rpm moves by about 0.0005 rpm per J/m^3 (``benchmarks/
#: ced_sensitivity.md``: 3-6 rpm for 0 -> 12,000), thousands of times less
#: than its bed-to-bed scatter; 0 and 4.3 J/m^3 are the same run too (the
#: search's first verification round at ``make demo``'s answer, measured:
#: 4.27 there, 0 here).
CED_SAME = 10.0


def near(a: dict, b: dict, sig: int = 6) -> bool:
    """Whether two runs' parameters (``SimParams.as_dict()``) are the same run:
    equal but for the fields of :data:`SOLVED`, each of which may differ by at
    most 2 units of its 6th significant digit (3.89802 and 3.89803 are the
    same run; 3.89802 and 3.89806 are not), and two CEDs also by less than
    :data:`CED_SAME`."""
    return _distance(a, b, sig) is not None


def _distance(a: dict, b: dict, sig: int = 6) -> float | None:
    """How far apart two runs that are the same run (:func:`near`) are: the sum
    of their solved parameters' relative differences; None where they are
    not the same run."""
    if a.keys() != b.keys():
        return None
    total = 0.0
    for k, x in a.items():
        y = b[k]
        if k not in SOLVED:
            if x != y:
                return None
            continue
        x, y = float(x), float(y)
        if x == y:
            continue
        scale = max(abs(x), abs(y))
        unit = 10.0 ** (math.floor(math.log10(scale)) - (sig - 1))
        digit = abs(x - y) <= 2.0 * unit * (1 + 1e-9)
        cohesion = k == "ced" and abs(x - y) < CED_SAME
        if not (digit or cohesion):
            return None
        total += abs(x - y) / scale
    return total


def _plain(obj):
    """*obj* as it reads back from a cache entry's JSON (tuples become lists)."""
    return json.loads(json.dumps(_clean(obj), default=str))


def _difference(cached: dict, wanted: dict) -> str:
    return ", ".join(
        f"{k} {cached[k]} for {wanted[k]}" for k in SOLVED if cached.get(k) != wanted.get(k)
    )


def _round(x: float, sig: int = 6) -> float:
    if x == 0 or not math.isfinite(x):
        return float(x)
    return float(f"{x:.{sig}g}")


def make_params(
    mass, ced, period, t_stall, seed=1, dt_scale=1.0, bulk_density=0.0, start="", sand=()
) -> SimParams:
    """SimParams with the drive rounded to 6 significant digits (stable cache keys).

    An empty drum has no bed: its CED, bulk density and sand settings are 0 /
    0 / ``()``, so the no-sand runs are shared by all moisture contents.
    *start* is the end state to start from (``""``: from rest; see
    :class:`~sandcal.seam.SimParams`), *sand* the run's own sand contact
    settings (``Settings.sand_for``)."""
    return SimParams(
        mass=float(mass),
        ced=_round(float(ced)) if mass > 0 else 0.0,
        period=_round(float(period)),
        t_stall=_round(float(t_stall)),
        seed=int(seed),
        dt_scale=float(dt_scale),
        bulk_density=_round(float(bulk_density)) if mass > 0 else 0.0,
        start=str(start),
        sand=tuple(sand) if mass > 0 else (),
    )


@dataclass
class Record:
    key: str
    params: SimParams
    result: SimResult
    cached: bool
    stage: str
    tags: set = field(default_factory=set)  # {(moisture, mass, point)}
    retry_of: str = ""
    replicate_of: str = ""

    @property
    def ok(self) -> bool:
        return self.result.status == "ok" and math.isfinite(self.result.rpm)


class Runner:
    """Runs simulations through the cache, inline, in a thread pool or on Dask."""

    def __init__(self, sim, cache: RunCache, *, workers=1, client=None, max_runs=80):
        self.sim = sim
        self.identity = sim.identity()
        self.cache = cache
        self.workers = max(1, int(workers))
        self.client = client
        self.max_runs = max_runs
        self.records: dict[str, Record] = {}
        self.stand_ins: dict[str, str] = {}  # cache entry -> the run it stands for
        self.interrupted: list[Record] = []  # stopped from outside: neither cached nor retried
        self.n_new = 0
        self.wall_s = 0.0

    def key(self, params: SimParams) -> str:
        return run_key(params, self.identity)

    def cached(self, key: str, params: SimParams, stage: str, tags) -> Record | None:
        """The record of a run found in the cache (:meth:`RunCache.find`), or None.

        The record is filed under the run's own *key*, with the parameters the
        entry was run at: where those differ in a last digit, what the search
        fits is what was run, and a calibration resumed on another machine
        takes the path it took where the cache was made."""
        found = self.cache.find(key, params, self.identity, self._taken(key))
        if found is None:
            return None
        entry, got, res = found
        if entry != key:
            log.info("run cache: entry %s stands for run %s (%s)", entry[:12], key[:12],
                     _difference(got.as_dict(), params.as_dict()))  # fmt: skip
        rec = Record(key, got, res, True, stage, set(tags))
        self.records[key] = rec
        self.stand_ins[entry] = key
        return rec

    def _taken(self, key: str) -> set:
        """Cache entries that are already a record of this runner other than
        run *key*'s, as themselves or standing for another run: one entry is
        one run, so it never stands for two (a search that asks for CEDs 3
        and 5 J/m^3 at the same drive gets two runs, as it would without the
        cache)."""
        return {k for k in self.records if k != key} | {
            e for e, k in self.stand_ins.items() if k != key
        }

    def _call(self, params: SimParams) -> SimResult:
        return _safe_call(self.sim, params)

    def budget_left(self) -> int:
        return self.max_runs - self.n_new

    def can_run(self, params_list) -> bool:
        """Whether any of *params_list* can be had: the budget allows a new
        run, or one of them is already done (this call or the cache)."""
        if self.budget_left() > 0:
            return True
        return any(
            self.key(p) in self.records
            or self.cache.find(self.key(p), p, self.identity, self._taken(self.key(p)))
            for p in params_list
        )

    def run(self, requests: list[tuple[SimParams, set, str]], desc="simulations") -> list[Record]:
        """Run (or fetch from the cache) every request; return their records.

        A failed run is retried once with half the time step. A run stopped
        from outside (``"interrupted"``) is not a result: no new run starts,
        those under way finish and are cached, and :class:`Interrupted` is raised.
        """
        from ..progress import progress

        out, todo = [], []
        seen = {}
        for params, tags, stage in requests:
            key = self.key(params)
            if key in seen:
                seen[key].tags |= tags
                continue
            rec = self.records.get(key)
            if rec is None:
                rec = self.cached(key, params, stage, tags)
            if rec is not None:
                rec.tags |= tags
                seen[key] = rec
                out.append(rec)
                if not rec.ok:
                    out.extend(self._cached_retry(rec, todo))
                continue
            rec = Record(key, params, SimResult("pending"), False, stage, set(tags))
            seen[key] = rec
            todo.append(rec)
        if not todo:
            return out
        n_allowed = max(0, self.budget_left())
        if len(todo) > n_allowed:
            log.warning(
                "run budget reached: %d of %d planned runs skipped",
                len(todo) - n_allowed,
                len(todo),
            )
            todo = todo[:n_allowed]
        bar = progress(total=len(todo), desc=desc, unit="run")
        t0 = time.perf_counter()
        try:
            for rec in self._execute(todo, bar):
                out.append(rec)
        finally:
            bar.close()
            self.wall_s += time.perf_counter() - t0
        self.raise_if_interrupted()
        return out

    def raise_if_interrupted(self) -> None:
        """Raise :class:`Interrupted` naming the first run stopped from outside, if any."""
        if self.interrupted:
            rec = self.interrupted[0]
            raise Interrupted(
                f"{len(self.interrupted)} run(s) stopped from outside, the first "
                f"at mass {rec.params.mass:g} kg: {rec.result.reason}"
            )

    def run_chains(
        self, chains: list[list[tuple[SimParams, set, str]]], desc="staged simulations"
    ) -> list[Record]:
        """Run (or fetch from the cache) chains of requests, each the lab's
        protocol on one bed: stage k starts from the end of stage k - 1.

        Each chain is a list of ``(params, tags, stage)`` in the order of the
        drives (increasing pressure); the params of a chain differ only in
        ``period`` and ``t_stall`` (and the first one's ``start``). A
        simulator with ``run_stages`` runs each chain as one simulation;
        another runs each stage from rest. Returns every stage's record (see
        :mod:`sandcal.calibrate.staged`); raises :class:`Interrupted` like
        :meth:`run`.
        """
        from .staged import run_chains

        return run_chains(self, chains, desc)

    def _retry(self, rec: Record) -> Record:
        """The pending retry of the failed run *rec* at half its time step."""
        params = replace(rec.params, dt_scale=rec.params.dt_scale * 0.5)
        return Record(self.key(params), params, SimResult("pending"), False, rec.stage,
                      set(rec.tags), retry_of=rec.key)  # fmt: skip

    def _cached_retry(self, rec: Record, todo: list) -> list[Record]:
        if rec.params.dt_scale <= 0.5 or rec.retry_of:
            return []
        retry = self._retry(rec)
        if retry.key in self.records:
            self.records[retry.key].tags |= rec.tags
            return [self.records[retry.key]]
        new = self.cached(retry.key, retry.params, rec.stage, rec.tags)
        if new is None:
            todo.append(retry)
            return []
        new.retry_of = rec.key
        return [new]

    def _finish(self, rec: Record, res: SimResult, bar) -> Record | None:
        rec.result = res
        if res.interrupted:  # not a result of the model: not cached, not retried
            log.warning("run interrupted (%s): %s", res.reason, rec.params)
            self.interrupted.append(rec)
            bar.update(1)
            return None
        self.cache.put(rec.key, rec.params, self.identity, res)
        self.records[rec.key] = rec
        self.n_new += 1
        bar.update(1)
        if not rec.ok:
            log.warning("run failed (%s): %s", res.reason or res.status, rec.params)
            if rec.params.dt_scale > 0.5 and not rec.retry_of:
                retry = self._retry(rec)
                bar.total += 1
                bar.refresh()
                return retry
        return None

    def _execute(self, todo: list[Record], bar):
        if self.client is None and self.workers == 1:
            queue = list(todo)
            while queue:
                rec = queue.pop(0)
                if rec.key in self.records and rec.result.status != "pending":
                    yield rec
                    continue
                res = self._call(rec.params)
                retry = self._finish(rec, res, bar)
                yield rec
                if self.interrupted:
                    return
                if retry is not None:
                    queue.insert(0, retry)
            return
        if self.client is not None:
            pool = self.client.get_executor(pure=False)
            own = False
        else:
            pool = ThreadPoolExecutor(max_workers=self.workers)
            own = True
        pending = {}
        try:
            for rec in todo:
                pending[pool.submit(_safe_call, self.sim, rec.params)] = rec
            while pending:
                done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                for fut in done:
                    rec = pending.pop(fut)
                    try:
                        res = fut.result()
                    except Exception as exc:  # noqa: BLE001 - the executor lost the run
                        res = SimResult("interrupted", reason=f"{type(exc).__name__}: {exc}")
                    retry = self._finish(rec, res, bar)
                    yield rec
                    if self.interrupted:  # start nothing new; the runs under way finish
                        for f in [f for f in pending if own and f.cancel()]:
                            del pending[f]
                        continue
                    if retry is not None:
                        pending[pool.submit(_safe_call, self.sim, retry.params)] = retry
        except BaseException:
            for fut in pending:
                fut.cancel()
            if own:  # the runs under way in the threads: stop their process groups too
                kill_children()
            raise
        finally:
            if own:
                pool.shutdown(wait=not pending, cancel_futures=True)


def kill_children() -> int:
    """SIGKILL the process group of every child process of this one (Linux,
    through ``/proc``; elsewhere nothing): the LAMMPS runs of the worker
    threads, each started in its own session, which a Ctrl-C of the calling
    thread does not reach. An interrupted run is not cached, so the next call
    runs it again. Returns how many groups were signalled."""
    import signal

    proc = Path("/proc")
    if not proc.is_dir():
        return 0
    me, n = os.getpid(), 0
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid != me:
            continue
        pid = int(entry.name)
        try:
            if os.getpgid(pid) == pid:  # a group leader (mpirun): its whole group, lmp too
                os.killpg(pid, signal.SIGKILL)
            else:  # in our own group: only itself
                os.kill(pid, signal.SIGKILL)
            n += 1
        except (ProcessLookupError, PermissionError):
            pass
    if n:
        log.warning("stopped %d simulation process(es) still running in the background", n)
    return n


def _safe_call(sim, params: SimParams) -> SimResult:
    """Call the simulator; an exception becomes a failed result (Ctrl-C passes)."""
    try:
        res = sim(params)
    except Exception as exc:  # noqa: BLE001 - any simulator error is a failed run
        return SimResult("failed", reason=f"{type(exc).__name__}: {exc}")
    if not isinstance(res, SimResult):
        return SimResult("failed", reason=f"simulator returned {type(res).__name__}")
    if res.status == "ok" and not math.isfinite(res.rpm):
        res = replace(res, status="failed", reason=res.reason or "non-finite rpm")
    return res
