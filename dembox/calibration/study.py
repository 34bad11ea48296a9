"""Many runs on Dask distributed, with a content-addressed result cache on disk.

    with Study(cache_dir, workers=2) as study:            # a local cluster of 2 workers
        results = study.map(task, payloads, label="impacts")
    with Study(cache_dir, scheduler="tcp://host:8786"):    # an existing cluster
        ...

* Every task is ``task(payload) -> dict`` (a module-level function, a JSON-ready
  payload and result). Its **key** is the sha256 of the task's name, the payload and
  the code version (dembox's version and the hash of the engine's sources), so the
  same simulation is never computed twice: a result found in the cache is returned
  without submitting anything; a task computed by a worker is written there
  (atomically: a complete file or none) by that worker before it returns.
* A task that raises is retried ``retries`` times; a worker that dies (killed,
  out of memory) loses only the task it was running, which the scheduler gives to
  another worker (``distributed.scheduler.allowed-failures``, 3 by default); the
  other results are already in the cache.
* Results do not depend on the number of workers: each is a pure function of its
  payload, and ``map`` returns them in the payloads' order.
* With ``scheduler``, the cache directory must be on a file system that the
  workers share with the client, and dembox must be installed on them.
"""
from __future__ import annotations

import hashlib
import importlib
import json
import logging
import os
import time
from pathlib import Path

from .. import __version__

CACHE_VERSION = 1


def _engine_hash() -> str:
    from ..engine import _engine_source_hash
    return _engine_source_hash()


def task_key(task_name: str, payload) -> str:
    blob = json.dumps({"task": task_name, "payload": payload, "dembox": __version__, "engine": _engine_hash(),
                       "cache": CACHE_VERSION}, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def cache_path(cache_dir, key: str) -> Path:
    return Path(cache_dir) / key[:2] / f"{key}.json"


def read_cached(cache_dir, key: str):
    p = cache_path(cache_dir, key)
    try:
        with open(p, encoding="utf-8") as fh:
            return json.load(fh)["result"]
    except (OSError, ValueError, KeyError):
        return None


def write_cached(cache_dir, key: str, task_name: str, payload, result) -> None:
    p = cache_path(cache_dir, key)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f"{p.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump({"task": task_name, "payload": payload, "result": result}, fh, allow_nan=True)
    os.replace(tmp, p)


def _resolve(task_name: str):
    module, _, name = task_name.rpartition(".")
    return getattr(importlib.import_module(module), name)


def run_task(task_name: str, payload, key: str, cache_dir: str):
    """What a worker runs: the cached result if another worker finished it, else compute and store."""
    found = read_cached(cache_dir, key)
    if found is not None:
        return found
    result = _resolve(task_name)(payload)
    write_cached(cache_dir, key, task_name, payload, result)
    return result


def task_name_of(fn) -> str:
    return f"{fn.__module__}.{fn.__qualname__}"


class Study:
    """A Dask client (local cluster or existing scheduler) and a result cache; see the module docstring."""

    def __init__(self, cache_dir, *, workers: int | None = None, scheduler: str | None = None,
                 threads_per_worker: int = 1, retries: int = 2, progress=None, worker_env: dict | None = None,
                 client=None):
        self.cache_dir = str(Path(cache_dir).resolve())     # workers may not share our working directory
        Path(self.cache_dir).mkdir(parents=True, exist_ok=True)
        self.workers = workers
        self.scheduler = scheduler
        self.threads_per_worker = threads_per_worker
        self.retries = retries
        self.progress = progress
        self.worker_env = dict(worker_env or {})
        self.client = client           # an existing distributed.Client (kept open by close())
        self.own_client = client is None
        self.cluster = None
        self.computed = 0          # tasks run on workers by this study
        self.cached = 0            # tasks answered from the cache

    # ------------------------------------------------------------------ cluster
    def start(self):
        if self.client is not None:
            return self
        from distributed import Client, LocalCluster
        if self.scheduler:
            self.client = Client(self.scheduler, timeout="30s")
        else:
            n = self.workers or max(1, (os.cpu_count() or 1) // max(1, self.threads_per_worker))
            env = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                   "NUMBA_NUM_THREADS": str(self.threads_per_worker)}
            env.update(self.worker_env)
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=self.threads_per_worker, processes=True,
                                        dashboard_address=":0", silence_logs=logging.ERROR, env=env)
            self.client = Client(self.cluster)
        return self

    def close(self):
        if self.client is not None and self.own_client:
            self.client.close()
        self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None

    def __enter__(self):
        return self                 # the cluster starts at the first task that is not in the cache

    def __exit__(self, *exc):
        self.close()

    @property
    def n_workers(self) -> int:
        if self.client is None:
            return 0
        return len(self.client.scheduler_info().get("workers", {}))

    # ------------------------------------------------------------------ tasks
    def map(self, fn, payloads: list, label: str = "tasks") -> list:
        """fn(payload) for every payload (cached results reused), in order."""
        name = task_name_of(fn)
        keys = [task_key(name, p) for p in payloads]
        results: list = [None] * len(payloads)
        todo = {}
        for i, k in enumerate(keys):
            r = read_cached(self.cache_dir, k)
            if r is not None:
                results[i] = r
            else:
                todo.setdefault(k, []).append(i)
        self.cached += len(payloads) - sum(len(v) for v in todo.values())
        total = len(payloads)
        done = total - sum(len(v) for v in todo.values())
        if self.progress:
            self.progress(label, done, total)
        if todo:
            self.start()
            from distributed import as_completed
            futures = {}
            for k, idx in todo.items():
                f = self.client.submit(run_task, name, payloads[idx[0]], k, self.cache_dir, key=f"{label}-{k}",
                                       retries=self.retries, pure=False)
                futures[f] = k
            last = 0.0
            for f in as_completed(list(futures)):
                k = futures[f]
                r = f.result()
                for i in todo[k]:
                    results[i] = r
                done += len(todo[k])
                self.computed += 1
                f.release()
                now = time.perf_counter()
                if self.progress and (now - last > 0.5 or done == total):
                    last = now
                    self.progress(label, done, total)
        return results


def probe_task(payload: dict) -> dict:
    """A task for checking a cluster and its fault handling: returns x^2 and the worker's pid.

    ``fail_once``: a file path; the first attempt creates it and raises (an exception: retried).
    ``die_once``: a file path; the first attempt creates it and kills its worker process (the
    scheduler gives the task to another worker)."""
    for key, die in (("fail_once", False), ("die_once", True)):
        marker = payload.get(key)
        if marker and not os.path.exists(marker):
            Path(marker).write_text(str(os.getpid()))
            if die:
                os._exit(1)
            raise RuntimeError(f"probe_task: planned failure ({marker})")
    if payload.get("sleep"):
        time.sleep(float(payload["sleep"]))
    return {"value": float(payload["x"]) ** 2, "pid": os.getpid()}
