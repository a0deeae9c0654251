"""Run a numba kernel (compiled with nogil=True) over row ranges in a thread pool.

The simulator's kernels write rows lo..hi of preallocated outputs; splitting the rows over
threads parallelises them without numba's parallel compilation, which costs many seconds on a
fresh machine. Small jobs (a sonar beam, a DVL query) run in the calling thread.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

MIN_ROWS = 20000  # below this, one thread
CHUNKS_PER_CPU = 4


@lru_cache(maxsize=1)
def _pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=max(1, os.cpu_count() or 1), thread_name_prefix="visnav-sim")


def run_rows(kernel, n_rows: int, *args) -> None:
    """kernel(lo, hi, *args) over [0, n_rows) in chunks, CHUNKS_PER_CPU per CPU (so that a
    costly part of an image does not leave the other threads idle), waiting for all."""
    workers = _pool()._max_workers
    if n_rows < MIN_ROWS or workers == 1:
        kernel(0, n_rows, *args)
        return
    chunks = min(workers * CHUNKS_PER_CPU, n_rows // (MIN_ROWS // 4))
    bounds = [n_rows * k // chunks for k in range(chunks + 1)]
    futures = [_pool().submit(kernel, lo, hi, *args) for lo, hi in zip(bounds[:-1], bounds[1:]) if hi > lo]
    for f in futures:
        f.result()
