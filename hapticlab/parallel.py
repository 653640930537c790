"""Independent jobs on a ``concurrent.futures`` executor: ``validate`` and ``analyze``.

One implementation for every command that runs many independent jobs (the
validation study's simulated sessions, the session files of a group analysis):
:func:`map_unordered` yields each job's result, or the exception it raised, as
soon as it finishes, on one of

- this process (one worker, no executor): the jobs in order, nothing pickled;
- a process pool of ``workers`` processes;
- any executor given, e.g. a Dask cluster's (``dask.distributed.Client(ADDRESS)
  .get_executor()``, what :func:`open_executor` returns for a scheduler address).

The functions and their arguments must be picklable for the pool and for Dask
(module-level functions, plain data).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from typing import Any


def map_unordered(
    fn: Callable[..., Any],
    jobs: Sequence[tuple],
    *,
    workers: int = 1,
    executor: Executor | None = None,
) -> Iterator[tuple[int, Any]]:
    """``(i, fn(*jobs[i]))`` for every job, in the order they finish.

    A job that raises an ``Exception`` yields ``(i, exception)`` instead, so one
    failure never loses the others. Stopping early (``KeyboardInterrupt``, or
    the caller leaving the loop) cancels the jobs not started and shuts an own
    pool down.

    Parameters
    ----------
    fn : callable
        Module-level (picklable) unless run in this process.
    jobs : sequence of tuple
        The positional arguments of each call.
    workers : int
        Processes of the default pool; 1 runs the jobs here, one after another
        (ignored when ``executor`` is given).
    executor : concurrent.futures.Executor, optional
        Run on this executor (not shut down here).
    """
    if executor is None and workers <= 1:
        for i, args in enumerate(jobs):
            try:
                result = fn(*args)
            except Exception as exc:  # noqa: BLE001 - a failed job must not lose the others
                result = exc
            yield i, result
        return
    own = executor is None
    pool = ProcessPoolExecutor(max_workers=workers) if own else executor
    futures: dict = {}
    try:
        futures = {pool.submit(fn, *args): i for i, args in enumerate(jobs)}
        for future in as_completed(futures):
            exc = future.exception()
            yield futures[future], exc if exc is not None else future.result()
    finally:
        for future in futures:
            future.cancel()
        if own:
            pool.shutdown(wait=True, cancel_futures=True)


class SchedulerUnavailable(RuntimeError):
    """A Dask scheduler was asked for but dask.distributed is missing or unreachable."""


@contextmanager
def open_executor(scheduler: str | None = None) -> Iterator[Executor | None]:
    """The executor of a Dask scheduler at ``scheduler`` (None without an address).

    Needs the optional extra ``dask`` (``pip install hapticlab[dask]``). The
    client is closed on leaving the block.

    Raises
    ------
    SchedulerUnavailable
        dask.distributed is not installed or no scheduler answers at the address.
    """
    if scheduler is None:
        yield None
        return
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise SchedulerUnavailable(
            "--scheduler needs dask.distributed: pip install 'hapticlab[dask]'"
        ) from exc
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerUnavailable(f"no Dask scheduler at {scheduler}: {exc}") from exc
    try:
        yield client.get_executor()
    finally:
        client.close()
