"""Where per-pair and per-tile work runs: worker processes on this machine, or a Dask distributed cluster.

Both give a concurrent.futures-style executor (`submit(fn, *args)` returns a future with `.result()`).
Local workers are started by the *spawn* method (OpenMP, which Open3D uses, deadlocks in a forked child)
and run one thread each. A cluster is one that is already running, reached at its scheduler's address
(`dask scheduler` and `dask worker` on the machines; the workers need this package installed and the dive
folders on a shared file system). Tasks take paths, arrays and small dataclasses and return arrays: Open3D
objects do not pickle. As with any spawned worker, a script that starts local workers needs the
`if __name__ == "__main__":` guard (a spawned worker imports the script's main module).
"""
from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

from stereo_rig.core.errors import VisnavError

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
CONNECT_TIMEOUT = "10s"      # to reach a scheduler


class SchedulerError(VisnavError):
    """A Dask scheduler that cannot be reached."""


@dataclass(frozen=True)
class Workers:
    """An executor and the number of tasks it runs at once (`slots`)."""
    executor: Executor
    slots: int

    def submit(self, fn, *args):
        return self.executor.submit(fn, *args)


def one_thread() -> None:
    """Worker initialiser: one thread for OpenMP (Open3D), BLAS, numba and OpenCV. The variables are read
    when those libraries load, which in a fresh worker is after this runs."""
    for name in THREAD_VARIABLES:
        os.environ[name] = "1"
    import cv2

    cv2.setNumThreads(1)


@contextmanager
def open_workers(workers: int = 2, scheduler: str | None = None) -> Iterator[Workers]:
    """`workers` local processes (spawned, one thread each), or, with `scheduler` (e.g. tcp://host:8786), the
    executor of the Dask cluster there (its slots: the workers' threads); closed when the block ends."""
    if scheduler is None:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max(workers, 1), mp_context=context, initializer=one_thread) as pool:
            yield Workers(pool, max(workers, 1))
        return
    from distributed import Client

    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as exc:
        raise SchedulerError(f"--scheduler {scheduler}: no Dask scheduler answers there ({exc})") from None
    with client:
        client.run(one_thread)
        with client.get_executor(pure=False) as pool:
            yield Workers(pool, max(1, sum(client.nthreads().values())))
