"""One parallel map for evaluation, search and rollouts: local processes or a Ray cluster.

    parallel_map(fn, items, *, workers=1, ray=None) == [fn(x) for x in items]

always in the order of ``items``, so a caller that reduces the results in order (a mean, a
sort with a stable key) gets bit-identical answers for any ``workers`` and with or without Ray:
nothing random may depend on which process runs an item (every item carries its own seed or
scenario). ``fn`` and the items must be picklable: a module-level function and plain data.

* ``workers=1`` and ``ray=None``: a plain loop in this process (no pickling, no processes).
* ``workers=N > 1``: a pool of N local processes started with ``forkserver`` (never ``fork``:
  a forked child of a process holding torch / DDS threads can deadlock). The pool is kept for
  the next call with the same N (worker start-up, ~1-2 s of imports, is paid once per process)
  and shut down at exit or by :func:`shutdown`. Each worker runs torch with one thread, so N
  workers use N cores instead of N x all of them.
* ``ray="auto"`` or ``ray="ray://HOST:PORT"`` / ``"HOST:PORT"``: one Ray task per item on that
  cluster (``ray.init(address=...)`` unless this process is already connected, e.g. a test that
  called ``ray.init(num_cpus=2)``); ``ray="local"`` starts a private local Ray with ``workers``
  CPUs. Ray is an optional extra (``make setup-ray``); without it a clear error says so.
"""
from __future__ import annotations

import atexit
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Iterable, List, Optional

_POOLS: dict = {}  # workers -> ProcessPoolExecutor


def _worker_init() -> None:
    """In each pool process: one torch thread (the pool is the parallelism), if torch is used."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency, but the map does not need it
        return
    torch.set_num_threads(1)


def _pool(workers: int) -> ProcessPoolExecutor:
    pool = _POOLS.get(workers)
    if pool is None:
        ctx = multiprocessing.get_context("forkserver")
        pool = _POOLS[workers] = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                                     initializer=_worker_init)
    return pool


def shutdown() -> None:
    """Stop the kept process pools (also registered at exit)."""
    while _POOLS:
        _, pool = _POOLS.popitem()
        pool.shutdown(wait=True, cancel_futures=True)


atexit.register(shutdown)


def check_workers(workers) -> int:
    """``workers`` as an int >= 1, or a ValueError naming it."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return workers


def _ray_module(address: str, workers: int):
    try:
        import ray
    except ImportError:
        raise ValueError(f"--ray {address}: Ray is not installed (it is an optional extra: "
                         "`make setup-ray`, or pip install the ray pinned in the Makefile)") from None
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    return ray


def _ray_call(fn, item):
    _worker_init()
    return fn(item)


def parallel_map(fn: Callable, items: Iterable, *, workers: int = 1, ray: Optional[str] = None) -> List:
    """``[fn(x) for x in items]`` computed by ``workers`` local processes or on Ray (module doc)."""
    workers = check_workers(workers)
    items = list(items)
    if ray is not None:
        if not isinstance(ray, str) or not ray:
            raise ValueError(f"ray must be an address, 'auto' or 'local', got {ray!r}")
        rt = _ray_module(ray, workers)
        remote = rt.remote(num_cpus=1)(_ray_call)
        fn_ref = rt.put(fn)
        return rt.get([remote.remote(fn_ref, x) for x in items])
    if workers == 1 or len(items) <= 1:
        return [fn(x) for x in items]
    chunk = max(1, len(items) // (4 * workers))
    return list(_pool(workers).map(fn, items, chunksize=chunk))


def parallel_imap(fn: Callable, items: Iterable, *, workers: int = 1):
    """Yield ``(index, fn(items[index]))`` as each item finishes (any order): for callers that
    store or report each result as it comes (``mrta tables``'s cache and progress). Local
    processes only (the same kept pool as :func:`parallel_map`); ``workers=1``: in order, in
    this process."""
    from concurrent.futures import as_completed

    workers = check_workers(workers)
    items = list(items)
    if workers == 1 or len(items) <= 1:
        for i, x in enumerate(items):
            yield i, fn(x)
        return
    pool = _pool(workers)
    futures = {pool.submit(fn, x): i for i, x in enumerate(items)}
    try:
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
    finally:
        for fut in futures:
            fut.cancel()


__all__ = ["parallel_map", "parallel_imap", "shutdown", "check_workers"]
