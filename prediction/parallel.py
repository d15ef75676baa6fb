"""Where independent tasks run: the small executor interface of :mod:`prediction.evaluation`.

The evaluation (:func:`prediction.evaluation.evaluate`: one task per predictor and chunk of
start points) and the fold fits of the identifications
(:func:`prediction.evaluation.identification.fit_folds`: one task per fold) split their work
into independent tasks ``fn(item, shared)`` and hand them to a :class:`TaskExecutor`: anything
with a ``serial`` flag and a ``map_unordered`` method. ``shared`` is the large read-only data
every task reads (tracks, maps, predictors): an executor sends it to each worker once, not
with every item. The results are put back in item order by the caller, so the numbers do not
depend on the executor, its number of workers or the order in which tasks finish.

- :class:`SerialExecutor` (the default): the tasks in this process, in order; nothing else is
  started or imported.
- :class:`ProcessExecutor`: a pool of ``workers`` processes of this machine (forked where the
  platform allows it, so ``shared`` is inherited, not pickled), each with one BLAS thread.

A Ray cluster's executor is built by the command-line layer
(:func:`scenarios.backends.map_executor`, ``pedmpc evaluate --backend ray``); this package
never imports Ray.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol, runtime_checkable

TaskFn = Callable[[Any, Any], Any]
"""A task: ``fn(item, shared) -> result`` (module-level, so that other processes can run it)."""


@runtime_checkable
class TaskExecutor(Protocol):
    """What :mod:`prediction.evaluation` needs of a place to run tasks.

    Attributes
    ----------
    serial : bool
        True when the tasks run in this process, one after the other (progress bars inside
        the tasks are then allowed).
    """

    serial: bool

    def map_unordered(
        self, fn: TaskFn, items: Sequence[Any], *, shared: Any = None
    ) -> Iterator[tuple[int, Any]]:
        """``(i, fn(items[i], shared))`` for every item, as each task finishes (any order).

        The first task that raises stops the others and its exception is raised here; a
        KeyboardInterrupt (Ctrl-C) stops them too.
        """
        ...


def map_ordered(executor: TaskExecutor, fn: TaskFn, items: Sequence[Any], *, shared: Any = None) -> list[Any]:
    """``[fn(item, shared) for item in items]`` on ``executor``, in item order."""
    out: list[Any] = [None] * len(items)
    for i, result in executor.map_unordered(fn, items, shared=shared):
        out[i] = result
    return out


class SerialExecutor:
    """The tasks in this process, in item order (the default executor)."""

    serial = True
    workers = 1

    def map_unordered(
        self, fn: TaskFn, items: Sequence[Any], *, shared: Any = None
    ) -> Iterator[tuple[int, Any]]:
        """``(i, fn(items[i], shared))`` in item order."""
        for i, item in enumerate(items):
            yield i, fn(item, shared)


_SHARED: list[Any] = [None]
"""The shared data of the pool this worker process belongs to (set by its initializer)."""


def _init_worker(shared: Any) -> None:
    """Pool worker initializer: keep ``shared``, one BLAS thread, Ctrl-C left to the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _SHARED[0] = shared
    single_blas_thread()


def single_blas_thread() -> None:
    """Fix this process's BLAS pools at one thread (a worker runs one task per CPU)."""
    from prediction.errors import ParameterError
    from prediction.lqr import set_blas_threads

    with contextlib.suppress(ParameterError):  # threadpoolctl missing: BLAS left alone
        set_blas_threads(1)


def _pool_call(fn: TaskFn, item: Any) -> Any:
    return fn(item, _SHARED[0])


class ProcessExecutor:
    """The tasks on a pool of ``workers`` processes of this machine.

    ``shared`` reaches each process once: forked processes inherit it (no pickling), other
    start methods receive it pickled in the initializer. Each worker runs with one BLAS
    thread. On an error or Ctrl-C the queued tasks are cancelled and the workers terminated.

    Parameters
    ----------
    workers : int
        Processes (>= 1).
    """

    serial = False

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))

    def map_unordered(
        self, fn: TaskFn, items: Sequence[Any], *, shared: Any = None
    ) -> Iterator[tuple[int, Any]]:
        """``(i, fn(items[i], shared))`` as each task finishes."""
        if not items:
            return
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("fork" if "fork" in methods else None)
        pool = ProcessPoolExecutor(
            max_workers=min(self.workers, len(items)),
            mp_context=context,
            initializer=_init_worker,
            initargs=(shared,),
        )
        finished = False
        try:
            futures: dict[Future, int] = {
                pool.submit(_pool_call, fn, item): i for i, item in enumerate(items)
            }
            while futures:
                done, _ = wait(set(futures), return_when=FIRST_COMPLETED)
                for fut in done:
                    yield futures.pop(fut), fut.result()
            finished = True
        finally:
            close_pool(pool, terminate=not finished)


def close_pool(pool: ProcessPoolExecutor, *, terminate: bool) -> None:
    """Shut ``pool`` down; with ``terminate`` cancel what is queued and kill the workers."""
    if not terminate:
        pool.shutdown(wait=True)
        return
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    for proc in processes:
        proc.join(timeout=2.0)


def local_executor(workers: int = 1) -> SerialExecutor | ProcessExecutor:
    """This process (``workers <= 1``) or a pool of ``workers`` processes."""
    return SerialExecutor() if int(workers) <= 1 else ProcessExecutor(workers)
