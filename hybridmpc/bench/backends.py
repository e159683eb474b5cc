"""Bench layer: the executors that run tasks -- in this process, in a process pool, or on Dask.

Each backend has ``name``, ``imap(tasks, on_start)`` (yields the results of
:func:`hybridmpc.bench.worker.run_task`, in completion order) and ``close(cancel=False)``;
:func:`backend` picks one from ``jobs`` and ``dask``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from . import worker
from .suites import Task

__all__ = ["backend"]


class _Serial:
    name = "serial"

    def __init__(self, quiet: bool) -> None:
        worker.set_quiet(quiet)

    def imap(self, tasks: Sequence[Task], on_start: Callable[[Task], None]) -> Iterator[dict]:
        for t in tasks:
            on_start(t)
            yield _call_run_task(t)

    def close(self, cancel: bool = False) -> None:
        pass


def _call_run_task(task: Task) -> dict:
    return worker.run_task(task)  # looked up at call time (tests may patch it)


class _Processes:
    name = "processes"

    def __init__(self, jobs: int, quiet: bool) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.ex = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                      initializer=worker.init_worker, initargs=(quiet,))

    def imap(self, tasks: Sequence[Task], on_start: Callable[[Task], None]) -> Iterator[dict]:
        from concurrent.futures import as_completed

        futures = [self.ex.submit(worker.run_task, t) for t in tasks]
        for f in as_completed(futures):
            yield f.result()

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for p in list(getattr(self.ex, "_processes", {}).values()):  # only our own workers
                with contextlib.suppress(Exception):
                    p.terminate()
        self.ex.shutdown(wait=not cancel, cancel_futures=True)


class _Dask:
    name = "dask"

    def __init__(self, address: Any) -> None:
        from distributed import Client

        if isinstance(address, Client):
            self.client, self.own = address, False
        else:
            self.client, self.own = Client(address, set_as_default=False), True
        self.futures: list = []

    def imap(self, tasks: Sequence[Task], on_start: Callable[[Task], None]) -> Iterator[dict]:
        from distributed import as_completed

        self.futures = [self.client.submit(worker.run_task, t, pure=False) for t in tasks]
        for f in as_completed(self.futures, loop=self.client.loop):
            yield f.result()
        self.futures = []

    def close(self, cancel: bool = False) -> None:
        if cancel and self.futures:
            with contextlib.suppress(Exception):
                self.client.cancel(self.futures)
        if self.own:
            self.client.close()


def backend(jobs: int, dask: Any, quiet: bool):
    """The Dask backend when ``dask`` (an address or a client) is given, else a pool of ``jobs``
    processes (spawned), else (``jobs`` <= 1) this process."""
    if dask is not None:
        from ..errors import ModelError

        try:
            return _Dask(dask)
        except ImportError:
            raise ModelError("--dask: Dask is not installed; `pip install 'hybridmpc[dask]'` provides it") from None
        except (OSError, TimeoutError) as exc:
            raise ModelError(f"--dask {dask}: cannot reach the scheduler ({exc})") from None
    if jobs is None or jobs <= 1:
        return _Serial(quiet)
    return _Processes(int(jobs), quiet)
