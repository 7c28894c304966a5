"""Evaluating (algorithm, dimension, parameters, trial) jobs: on-disk cache, Dask execution.

Every job's result (the trial's RMSEs, extra figures, CPU seconds) is written to its own JSON file
named by a hash of what determines it: the algorithm, 9D/6D, the parameters that differ from the
defaults, the trial (name and file size) and the version of what computes it (the peer package's,
or a digest of our compiled core). A sweep that is interrupted therefore resumes where it stopped,
and a grid point equal to the defaults reuses the default run. Jobs run on a Dask cluster (a local
one of ``workers`` processes by default, or the scheduler at ``scheduler``; its workers must be
able to import ``mpo_ahrs`` and read the trial files at the same paths), or in this process when
``workers`` is 0.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..log import LogError
from . import algorithms
from .metric import trial_rmse
from .trials import load_trial

__all__ = ["Job", "Executor", "compute_job", "default_cache_dir", "METRIC_VERSION"]

#: Rough cost per sample relative to a compiled batch filter (for the order of submission only).
_RELATIVE_COST = {"ahrs-ekf": 1000, "madgwick": 500, "mahony": 500, "fusion": 20}

#: Bump when the metric or the scored samples change: old cache entries then stop matching.
METRIC_VERSION = 1


@dataclass(frozen=True)
class Job:
    """One algorithm over one trial with one parameter set (canonical: defaults left out)."""

    algorithm: str
    nine_d: bool
    params: tuple[tuple[str, Any], ...]
    path: str

    @staticmethod
    def make(algorithm: str, nine_d: bool, params: Mapping[str, Any], path: str | Path) -> "Job":
        canon = algorithms.canonical_params(algorithm, nine_d, params)
        return Job(algorithm, nine_d, tuple((k, _freeze(v)) for k, v in canon.items()), str(path))

    @property
    def trial(self) -> str:
        return Path(self.path).stem

    @property
    def dim(self) -> str:
        return "9D" if self.nine_d else "6D"

    @property
    def group(self) -> str:
        """The cache folder of the job's results."""
        return self.algorithm

    @property
    def cost(self) -> float:
        """Rough relative cost (the order of submission only)."""
        return _RELATIVE_COST.get(self.algorithm, 1)

    def param_dict(self) -> dict[str, Any]:
        return dict(self.params)

    def key(self) -> str:
        ident = {"algorithm": self.algorithm, "dim": self.dim, "params": self.params, "trial": self.trial,
                 "size": os.path.getsize(self.path), "version": algorithms.version(self.algorithm),
                 "metric": METRIC_VERSION}
        return hashlib.sha256(json.dumps(ident, sort_keys=True, default=list).encode()).hexdigest()[:32]


def _freeze(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def compute_job(job: Job) -> dict[str, Any]:
    """Run one job and score it. A setting the algorithm rejects, or an exception inside a peer
    library, is a result (NaN RMSEs and the message): the same input fails the same way again."""
    tr = load_trial(job.path)
    c0 = time.process_time()
    try:
        q, extra = algorithms.run(job.algorithm, tr, job.nine_d, job.param_dict())
        rmse = trial_rmse(q, tr.ref, tr.scored)
        error = None
    except Exception as e:  # noqa: BLE001 - see docstring; the message is kept with the result
        rmse, extra, error = {"total": math.nan, "heading": math.nan, "inclination": math.nan}, {}, \
            f"{type(e).__name__}: {e}"
    return {"algorithm": job.algorithm, "dim": job.dim, "params": job.param_dict(), "trial": job.trial,
            "rmse": rmse, "extra": extra, "error": error, "cpu_s": time.process_time() - c0,
            "samples": int(len(tr.t))}


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/mpo-ahrs/bench-broad`` (``~/.cache/...`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mpo-ahrs" / "bench-broad"


@dataclass
class Executor:
    """Runs jobs through the cache and, for the missing ones, on Dask or in this process.

    ``computed`` and ``cached`` count the jobs of this executor's lifetime.
    """

    cache_dir: Path | None = None
    workers: int = 2
    scheduler: str | None = None
    progress: bool = True
    computed: int = 0
    cached: int = 0
    _client: Any = field(default=None, repr=False)
    _cluster: Any = field(default=None, repr=False)

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def client(self) -> Any:
        """The Dask client, started on first use; None when running in this process."""
        if self._client is None and (self.scheduler or self.workers > 0):
            try:
                from dask.distributed import Client, LocalCluster
            except ImportError:
                raise LogError("running on Dask needs the packages dask and distributed (pip install "
                               "'mpo-ahrs[bench]'); --workers 0 runs without them") from None

            if self.scheduler:
                self._client = Client(self.scheduler)
            else:
                # One single-threaded process per worker: the peers' Python loops hold the GIL.
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             dashboard_address=":0", silence_logs=logging.ERROR)
                self._client = Client(self._cluster)
        return self._client

    def describe(self) -> str:
        if self.scheduler:
            return f"Dask scheduler {self.scheduler}"
        if self.workers > 0:
            return f"local Dask cluster of {self.workers} single-threaded worker processes"
        return "this process (no Dask)"

    def _path(self, job: Job) -> Path | None:
        return None if self.cache_dir is None else Path(self.cache_dir) / job.group / f"{job.key()}.json"

    def _load(self, job: Job) -> dict[str, Any] | None:
        p = self._path(job)
        if p is None or not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            return None  # a torn write of an interrupted run: recompute

    def _store(self, job: Job, result: dict[str, Any]) -> None:
        p = self._path(job)
        if p is None:
            return
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(result))
        tmp.replace(p)  # atomic: a reader never sees half a file

    def run(self, jobs: Sequence[Any], desc: str = "jobs", compute: Callable[[Any], dict[str, Any]] = compute_job
            ) -> list[dict[str, Any]]:
        """The results of ``jobs`` in their order (cached ones read, the others computed by
        ``compute``, a module-level function that Dask workers can import). A job is hashable and
        has ``key()``, ``group`` and ``cost`` as :class:`Job` has."""
        unique = list(dict.fromkeys(jobs))
        results: dict[Job, dict[str, Any]] = {}
        todo = []
        for j in unique:
            r = self._load(j)
            if r is None:
                todo.append(j)
            else:
                results[j] = r
        self.cached += len(unique) - len(todo)
        bar = _bar(len(unique), len(unique) - len(todo), desc, self.progress and bool(todo))
        try:
            for j, r in self._compute(todo, compute):
                self._store(j, r)
                results[j] = r
                self.computed += 1
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
        return [results[j] for j in jobs]

    def _compute(self, jobs: list[Any], compute: Callable[[Any], dict[str, Any]]) -> Iterator[tuple[Any, dict[str, Any]]]:
        if not jobs:
            return
        client = self.client()
        if client is None:
            for j in jobs:
                yield j, compute(j)
            return
        from dask.distributed import as_completed

        # Longest first, so that the cheap runs fill the gaps at the end: the pure-Python peers cost
        # up to a thousand times more per sample than the compiled ones.
        order = sorted(jobs, key=lambda j: -j.cost)
        futures = {client.submit(compute, j, pure=False): j for j in order}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()


def _bar(total: int, initial: int, desc: str, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="run", leave=False, dynamic_ncols=True)
