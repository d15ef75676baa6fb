"""Where sweep tasks, evaluations and fold fits run: this machine (``local``) or a Ray cluster
(``ray``).

Every executor has one method, used by :func:`scenarios.sweep.run_tasks` and
:func:`scenarios.study.stream_study`::

    executor.run(pending_tasks, record, stop_event)

It runs the tasks of the iterable ``pending_tasks`` (read lazily: a huge study is never held
as a list) and calls ``record(row)`` in the calling process with each finished row (the row
of :func:`scenarios.sweep.run_task`: key, status, metrics or error) in completion order; on
``stop_event`` (set by Ctrl-C) it stops and raises :class:`KeyboardInterrupt`. The callers
store the rows (:class:`scenarios.sweep_store.EpisodeStore`) and sort them by task order
before summarizing, so the table does not depend on the executor, the number of workers or
the completion order.

- :class:`LocalExecutor`: the tasks in this process (``workers=1``: a stop request waits for
  the running episode), or on a process pool (a stop terminates the workers at once).
- :class:`RayExecutor`: a ``@ray.remote(max_retries=3)`` task per episode on an existing
  cluster (``address``: ``"auto"``, ``"ray://host:10001"``, ``"host:6379"``) or on a local
  Ray started for the run with ``workers`` CPUs and shut down after it. A worker process that
  dies (killed, out of memory) has its task retried by Ray; each task's row is recorded once.
  At most :data:`IN_FLIGHT_PER_CPU` tasks per cluster CPU are submitted at a time, so the
  driver's memory does not grow with the task list. Workers run with one BLAS thread
  (:data:`WORKER_ENV`), reuse their process (and so the planner cache of
  :mod:`scenarios.sweep`) from task to task, and install the large shared data once per
  process from Ray's object store (:func:`shared_data`: the DUT tracks of dataset replays, the
  RL baseline's cached value functions) instead of receiving it with every task.

The evaluation and the identification (:mod:`prediction.evaluation`, which never imports this
layer) take a :class:`prediction.parallel.TaskExecutor` instead: :func:`map_executor` builds
the local one (this process or a process pool) or :class:`RayMapExecutor` (``fn(item,
shared)`` as Ray tasks, ``shared`` put in the object store once and fetched once per worker
process, with the same retries, BLAS pinning and in-flight limit).

Ray is an optional dependency (``pip install 'pedmpc[cluster]'``): this module imports it
only when a Ray executor runs, and :func:`import_ray` names the extra when it is missing.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from prediction.errors import PedmpcError
from prediction.parallel import TaskExecutor, close_pool, local_executor

if TYPE_CHECKING:
    from scenarios.spec import Scenario
    from scenarios.sweep_store import Task

BACKENDS = ("local", "ray")
"""Names of the executors (``--backend``)."""
CLUSTER_EXTRA = "pedmpc[cluster]"
"""The optional extra that installs Ray."""
RAY_REQUIREMENT = "ray>=2.9"
"""What the extra requires (``ray[default]`` adds the dashboard)."""
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Environment of every Ray worker process: one BLAS thread (one episode per CPU)."""
IN_FLIGHT_PER_CPU = 4
"""Tasks submitted and not yet recorded, per CPU (of the pool or the cluster)."""
MAX_RETRIES = 3
"""Times Ray runs a task again whose worker process died."""
POLL_S = 0.2
"""Longest wait [s] for a result before the stop request is checked again."""
MAX_SHARED_BYTES = 512 * 2**20
"""Largest RL value-function cache [bytes] shipped to the workers."""

Record = Callable[[dict[str, Any]], None]
TaskFn = Callable[["Task"], dict[str, Any]]


class BackendError(PedmpcError, RuntimeError):
    """A backend cannot be used: Ray missing, a cluster unreachable, an option out of place."""


class Executor(Protocol):
    """What :func:`scenarios.sweep.run_tasks` needs of a backend."""

    name: str
    serial: bool

    def run(self, tasks: Iterable[Task], record: Record, stop: threading.Event) -> None:
        """Run ``tasks``, ``record`` each row here; raise KeyboardInterrupt on ``stop``."""


def _default_task_fn() -> TaskFn:
    from scenarios.sweep import run_task

    return run_task


# ---------------------------------------------------------------------------- local
def _ignore_sigint() -> None:
    """Pool worker initializer: Ctrl-C is the parent's to handle (it terminates the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalExecutor:
    """Tasks in this process (``workers <= 1``) or on a pool of ``workers`` processes.

    Parameters
    ----------
    workers : int
        Processes; 1 runs the tasks here (a stop request waits for the running episode).
    task_fn : callable, optional
        Runs one task and returns its row (default :func:`scenarios.sweep.run_task`; with a
        pool it must be a module-level function).
    """

    name = "local"

    def __init__(self, workers: int = 1, *, task_fn: TaskFn | None = None) -> None:
        self.workers = max(1, int(workers))
        self.serial = self.workers <= 1
        self.task_fn = task_fn

    def run(self, tasks: Iterable[Task], record: Record, stop: threading.Event) -> None:
        """Run ``tasks``, recording each row; a stop request raises KeyboardInterrupt."""
        fn = self.task_fn or _default_task_fn()
        if self.serial:
            _run_serial(fn, tasks, record, stop)
        else:
            _run_pool(fn, tasks, self.workers, record, stop)


def _run_serial(fn: TaskFn, tasks: Iterable[Task], record: Record, stop: threading.Event) -> None:
    """Run ``tasks`` in this process, checking for a stop request between episodes."""
    for task in tasks:
        if stop.is_set():
            raise KeyboardInterrupt
        record(fn(task))


def _run_pool(fn: TaskFn, tasks: Iterable[Task], workers: int, record: Record, stop: threading.Event) -> None:
    """Run ``tasks`` on ``workers`` processes (at most :data:`IN_FLIGHT_PER_CPU` per worker
    submitted at a time), recording rows as they come back.

    On a stop request the pending tasks are cancelled and the workers terminated at once
    (their running episodes are lost, the recorded ones kept).
    """
    from scenarios.sweep import _error_row

    pool = ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
    it, limit = iter(tasks), IN_FLIGHT_PER_CPU * workers
    futures: dict[Future, Task] = {}
    finished = False
    try:
        _fill(futures, it, limit, lambda t: pool.submit(fn, t))
        while futures:
            if stop.is_set():
                raise KeyboardInterrupt
            ready, _ = wait(set(futures), timeout=POLL_S, return_when=FIRST_COMPLETED)
            for fut in ready:
                task = futures.pop(fut)
                exc = fut.exception()
                if isinstance(exc, KeyboardInterrupt):
                    raise KeyboardInterrupt
                record(_error_row(task, exc) if exc is not None else fut.result())
            _fill(futures, it, limit, lambda t: pool.submit(fn, t))
        finished = True
    finally:
        close_pool(pool, terminate=not finished)


def _fill(in_flight: dict[Any, Any], it: Iterator[Any], limit: int, submit: Callable[[Any], Any]) -> None:
    """Submit tasks from ``it`` until ``limit`` are in flight (or ``it`` is exhausted)."""
    while len(in_flight) < limit:
        task = next(it, None)
        if task is None:
            return
        in_flight[submit(task)] = task


# ---------------------------------------------------------------------------- ray: connection
def import_ray(option: str = "--backend ray") -> Any:
    """The ``ray`` module.

    Raises
    ------
    BackendError
        Ray is not installed (the message names ``option`` and the extra to install).
    """
    try:
        import ray
    except ImportError:
        raise BackendError(
            f"{option} needs Ray, which is not installed: pip install "
            f"'{CLUSTER_EXTRA}' (the optional extra 'cluster': "
            f"{RAY_REQUIREMENT}; 'ray[default]' adds the dashboard)"
        ) from None
    return ray


@dataclass
class RayCluster:
    """The Ray cluster a run uses.

    Attributes
    ----------
    cpus : int
        CPUs of the cluster (every node).
    nodes : int
        Alive nodes.
    origin : str
        ``"started"`` (a local Ray started for this run, shut down after it), ``"connected"``
        (an existing cluster at an address, left running) or ``"initialized"`` (``ray.init``
        called before by this process, left as it is).
    dashboard : str
        The dashboard's URL (empty when it does not run: ``ray`` without ``[default]``).
    """

    cpus: int
    nodes: int
    origin: str
    dashboard: str = ""

    @property
    def started(self) -> bool:
        """A local Ray was started for this run."""
        return self.origin == "started"

    def describe(self, address: str | None) -> str:
        """One line for the command's log."""
        where = {
            "started": "a local Ray started for this run",
            "connected": f"the Ray cluster at {address}",
            "initialized": "the Ray already initialized in this process",
        }[self.origin]
        board = f"; dashboard {self.dashboard}" if self.dashboard else ""
        return f"ray: {where}: {self.cpus} CPUs on {self.nodes} node(s){board}"


@contextlib.contextmanager
def connect_ray(
    address: str | None = None, workers: int | None = None, *, option: str = "--address"
) -> Iterator[RayCluster]:
    """Connect to Ray for a run: the cluster at ``address``, or a local Ray with ``workers``
    CPUs (``address`` None) shut down at the end. A Ray already initialized in this process
    (``ray.init`` by the caller) is used as it is and left running.

    Raises
    ------
    BackendError
        Ray missing, or no cluster at ``address`` (the message names ``option``).
    """
    ray = import_ray()
    if ray.is_initialized():
        yield _cluster(ray, origin="initialized", dashboard="")
        return
    kwargs: dict[str, Any] = {"logging_level": logging.WARNING}
    if address is None:
        kwargs.update(address="local", num_cpus=int(workers or os.cpu_count() or 1))
    else:
        kwargs["address"] = address
    try:
        context = ray.init(**kwargs)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if address is None:
            raise BackendError(f"--backend ray: cannot start a local Ray ({text})") from None
        raise BackendError(
            f"{option} {address}: cannot reach a Ray cluster ({text}); start "
            "one with 'ray start --head' or give its address"
        ) from None
    try:
        yield _cluster(
            ray,
            origin="started" if address is None else "connected",
            dashboard=getattr(context, "dashboard_url", "") or "",
        )
    finally:
        with contextlib.suppress(Exception):
            ray.shutdown()


def _cluster(ray: Any, *, origin: str, dashboard: str) -> RayCluster:
    cpus = int(ray.cluster_resources().get("CPU", 1))
    nodes = sum(bool(n.get("Alive")) for n in ray.nodes())
    url = f"http://{dashboard}" if dashboard and not dashboard.startswith("http") else dashboard
    return RayCluster(max(1, cpus), max(1, nodes), origin, url)


# ---------------------------------------------------------------------------- ray: tasks
@dataclass
class WorkerStats:
    """What the workers of a Ray run reported (small counters: the driver stays flat).

    Attributes
    ----------
    tasks : int
        Results received.
    processes : set of (str, int)
        ``(node id, pid)`` of every worker process that ran a task.
    planner_builds : int
        Planners built (once per process and set of planner options when workers are reused).
    setup_s : float
        Time spent installing the shared data in the workers [s] (summed).
    first_task_s : list of float
        Run time [s] of each worker process's first task (imports done lazily, compiled
        kernels loaded from their cache, the planner built).
    task_s : float
        Run time of every task [s] (summed).
    """

    tasks: int = 0
    processes: set[tuple[str, int]] = field(default_factory=set)
    planner_builds: int = 0
    setup_s: float = 0.0
    first_task_s: list[float] = field(default_factory=list)
    task_s: float = 0.0

    def add(self, info: Mapping[str, Any]) -> None:
        """Count one task's report."""
        self.tasks += 1
        self.processes.add((str(info.get("node", "")), int(info.get("pid", 0))))
        self.planner_builds += int(info.get("planner_builds", 0))
        self.setup_s += float(info.get("setup_s", 0.0))
        self.task_s += float(info.get("run_s", 0.0))
        if info.get("first"):
            self.first_task_s.append(float(info.get("run_s", 0.0)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        return {
            "tasks": self.tasks,
            "worker_processes": len(self.processes),
            "planner_builds": self.planner_builds,
            "setup_s": round(self.setup_s, 3),
            "first_task_s": [round(t, 2) for t in self.first_task_s],
            "task_s": round(self.task_s, 1),
        }


class RayExecutor:
    """Tasks as Ray remote tasks (see the module docstring).

    Parameters
    ----------
    address : str, optional
        An existing cluster (``"auto"``, ``"host:6379"``, ``"ray://host:10001"``); None starts
        a local Ray with ``workers`` CPUs for the run.
    workers : int, optional
        CPUs of the local Ray (default: every CPU); not used with ``address``.
    in_flight : int, optional
        Tasks submitted at a time (default :data:`IN_FLIGHT_PER_CPU` x the cluster's CPUs).
    task_fn : callable, optional
        Runs one task in a worker (default :func:`scenarios.sweep.run_task`).
    shared : dict, optional
        Data put in the object store once and installed in each worker process before its
        first task (:func:`shared_data`).
    announce : callable, optional
        Called with a line describing the cluster once connected.
    """

    name = "ray"
    serial = False

    def __init__(
        self,
        *,
        address: str | None = None,
        workers: int | None = None,
        in_flight: int | None = None,
        task_fn: TaskFn | None = None,
        shared: Mapping[str, Any] | None = None,
        announce: Callable[[str], None] | None = None,
    ) -> None:
        self.address, self.workers, self.in_flight = address, workers, in_flight
        self.task_fn, self.shared, self.announce = task_fn, dict(shared or {}), announce
        self.stats = WorkerStats()
        self.cluster: RayCluster | None = None

    def run(self, tasks: Iterable[Task], record: Record, stop: threading.Event) -> None:
        """Run ``tasks`` on the cluster, recording each row once; a stop request cancels the
        tasks in flight (their workers are killed) and raises KeyboardInterrupt."""
        ray = import_ray()
        with connect_ray(self.address, self.workers) as cluster:
            self.cluster = cluster
            if self.announce:
                self.announce(cluster.describe(self.address))
            remote = ray.remote(
                max_retries=MAX_RETRIES, num_cpus=1, runtime_env={"env_vars": dict(WORKER_ENV)}
            )(_ray_task)
            shared = [put_private(ray, self.shared)] if self.shared else []
            limit = self.in_flight or IN_FLIGHT_PER_CPU * cluster.cpus
            fn = self.task_fn or _default_task_fn()
            self._loop(ray, lambda t: remote.remote(fn, t, shared), iter(tasks), limit, record, stop)

    def _loop(
        self,
        ray: Any,
        submit: Callable[[Task], Any],
        it: Iterator[Task],
        limit: int,
        record: Record,
        stop: threading.Event,
    ) -> None:
        """Keep ``limit`` tasks in flight; record results as they come; cancel on a stop."""
        in_flight: dict[Any, Task] = {}
        try:
            _fill(in_flight, it, limit, submit)
            while in_flight:
                if stop.is_set():
                    raise KeyboardInterrupt
                refs = list(in_flight)
                ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)  # all done now
                if not ready:
                    ready, _ = ray.wait(refs, num_returns=1, timeout=POLL_S)
                for ref in ready:
                    row = self._result(ray, ref, in_flight.pop(ref), stop)
                    record(row)
                _fill(in_flight, it, limit, submit)
        except BaseException:
            for ref in in_flight:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise

    def _result(self, ray: Any, ref: Any, task: Task, stop: threading.Event) -> dict[str, Any]:
        """The row of a finished remote task (an error row when it failed for good)."""
        from scenarios.sweep import _error_row

        try:
            row, info = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause
            if stop.is_set() or isinstance(cause, KeyboardInterrupt):
                raise KeyboardInterrupt from None
            return _error_row(task, cause if isinstance(cause, BaseException) else exc)
        except ray.exceptions.RayError as exc:  # the worker died MAX_RETRIES + 1 times, a node
            if stop.is_set() or isinstance(exc, ray.exceptions.TaskCancelledError):
                raise KeyboardInterrupt from None
            lines = str(exc).strip().splitlines()
            return _error_row(task, f"{type(exc).__name__}: {lines[0] if lines else ''}")
        self.stats.add(info)
        return row


# ---------------------------------------------------------------------------- ray: workers
def put_private(ray: Any, value: Any) -> Any:
    """Put ``value`` in the object store as one pickled blob (:func:`get_private` reads it).

    Ray hands numpy arrays out of its store as read-only views; compiled kernels (numba)
    type a read-only array apart from a writable one and so find no cached compilation
    for it: a worker would compile them again (tens of seconds) and any code writing into
    the arrays would fail. One blob unpickled once per worker process gives it private,
    writable copies.
    """
    return ray.put(ray.cloudpickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))


def get_private(ray: Any, ref: Any) -> Any:
    """The value :func:`put_private` stored, as this process's own (writable) copy."""
    return pickle.loads(ray.get(ref))


_INSTALLED: set[str] = set()
"""Object ids of the shared data installed in this worker process."""
_TASKS_RUN = [0]
"""Tasks this worker process has run."""


def _ray_task(fn: TaskFn, task: Task, shared: Sequence[Any]) -> tuple[dict[str, Any], dict]:
    """Remote body: install the shared data (first task of the process), run ``fn(task)``.

    Returns the row and a small report: pid, node, planners built by this task, set-up and
    run time [s], whether it was the process's first task.
    """
    from scenarios import sweep

    t0 = time.perf_counter()
    _install_shared(shared)
    t1 = time.perf_counter()
    before = len(sweep._WORKER_PLANNERS)
    row = fn(task)
    _TASKS_RUN[0] += 1
    return row, {
        "pid": os.getpid(),
        "node": _node_id(),
        "setup_s": t1 - t0,
        "run_s": time.perf_counter() - t1,
        "first": _TASKS_RUN[0] == 1,
        "planner_builds": len(sweep._WORKER_PLANNERS) - before,
    }


def _node_id() -> str:
    with contextlib.suppress(Exception):
        import ray

        return ray.get_runtime_context().get_node_id()
    return ""


def _install_shared(refs: Sequence[Any]) -> None:
    """Install each shared object (a dict of :data:`_INSTALLERS` names) once per process."""
    for ref in refs:
        oid = ref.hex()
        if oid in _INSTALLED:
            continue
        import ray

        for name, value in get_private(ray, ref).items():
            _INSTALLERS[name](value)
        _INSTALLED.add(oid)


_REPLAYS: dict[str, Mapping[str, Any]] = {}
"""Replayed datasets installed in this worker process: name -> candidates and road x [m]."""


def _install_replays(data: Mapping[str, Mapping[str, Any]]) -> None:
    """Serve the dataset replays' tracks from ``data`` (no dataset read on this node): the
    readers of :mod:`scenarios.replays` and :mod:`prediction.evaluation.datasets` are wrapped
    once per process to answer from :data:`_REPLAYS` (for the default data folder) and to
    read the files for anything else."""
    import prediction.evaluation.datasets as datasets
    import scenarios.replays as replays

    _REPLAYS.update(data)
    read_candidates, read_road_x = replays.replay_candidates, datasets.dut_road_x
    if getattr(read_candidates, "shared", False):
        return

    def replay_candidates(dataset: str = "dut", root: str | None = None) -> tuple:
        if root is None and dataset in _REPLAYS:
            return _REPLAYS[dataset]["candidates"]
        return read_candidates(dataset, root)

    def dut_road_x(root: str | None = None) -> float:
        if root is None and "dut" in _REPLAYS:
            return float(_REPLAYS["dut"]["road_x"])
        return read_road_x(root)

    replay_candidates.shared = dut_road_x.shared = True  # type: ignore[attr-defined]
    replays.replay_candidates = replay_candidates  # type: ignore[assignment]
    datasets.dut_road_x = dut_road_x  # type: ignore[assignment]


def _install_rl_cache(files: Mapping[str, bytes]) -> None:
    """Write the RL value functions this node's cache lacks (no value iteration here)."""
    from prediction.baselines.value_iteration import default_cache_dir

    folder = default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        target = folder / name
        if not target.is_file():
            tmp = folder / f".{name}.{os.getpid()}.tmp"
            tmp.write_bytes(data)
            os.replace(tmp, target)


_INSTALLERS: dict[str, Callable[[Any], None]] = {"replays": _install_replays, "rl_cache": _install_rl_cache}


def shared_data(scenarios: Iterable[Scenario], predictors: Iterable[str]) -> dict[str, Any]:
    """The large data the workers of these scenarios and predictors need, read here once.

    ``replays``: for each replayed dataset (``dataset = "dut"``), its candidate tracks and the
    recorded road's centre line (:mod:`scenarios.replays`; skipped when the data is missing
    here: the workers then read their own or report the error); ``rl_cache``: the RL baseline's
    value functions cached on this machine (``vi-*.npz``, at most :data:`MAX_SHARED_BYTES`).
    """
    from scenarios.errors import ScenarioError

    out: dict[str, Any] = {}
    datasets = sorted({p.dataset for sc in scenarios for p in sc.pedestrians if p.dataset})
    if datasets:
        from prediction.evaluation.datasets import dut_road_x
        from scenarios.replays import replay_candidates

        with contextlib.suppress(ScenarioError, OSError):
            out["replays"] = {
                d: {"candidates": replay_candidates(d), "road_x": dut_road_x()} for d in datasets
            }
    if "rl" in set(predictors):
        files = _rl_cache_files()
        if files:
            out["rl_cache"] = files
    return out


def _rl_cache_files() -> dict[str, bytes]:
    from prediction.baselines.value_iteration import default_cache_dir

    paths = sorted(Path(default_cache_dir()).glob("vi-*.npz"))
    if sum(p.stat().st_size for p in paths) > MAX_SHARED_BYTES:
        return {}
    return {p.name: p.read_bytes() for p in paths}


# ---------------------------------------------------------------------------- generic map
_SHARED_VALUES: dict[str, Any] = {}
"""Shared objects of :class:`RayMapExecutor` fetched in this worker process (the latest few)."""


def _ray_call(fn: Callable[[Any, Any], Any], item: Any, shared: Sequence[Any]) -> Any:
    """Remote body of :class:`RayMapExecutor`: ``fn(item, shared_value)``, pickled (the
    driver unpickles its own writable copy, as :func:`get_private`)."""
    import ray

    value = None
    if shared:
        oid = shared[0].hex()
        if oid not in _SHARED_VALUES:
            while len(_SHARED_VALUES) >= 2:
                _SHARED_VALUES.pop(next(iter(_SHARED_VALUES)))
            _SHARED_VALUES[oid] = get_private(ray, shared[0])
        value = _SHARED_VALUES[oid]
    return ray.cloudpickle.dumps(fn(item, value), protocol=pickle.HIGHEST_PROTOCOL)


class RayMapExecutor:
    """A :class:`prediction.parallel.TaskExecutor` on Ray: ``fn(item, shared)`` as Ray tasks.

    ``shared`` is put in the object store once per call and fetched once per worker process
    (not sent with every item); ``fn`` must be a module-level function (or one Ray can pickle
    by value). Workers run with :data:`WORKER_ENV` (one BLAS thread); a task whose worker died
    is run again (:data:`MAX_RETRIES`); at most :data:`IN_FLIGHT_PER_CPU` tasks per cluster CPU
    are submitted at a time. The first task error is raised as its original exception; Ctrl-C
    cancels the tasks in flight. Each :meth:`map_unordered` call connects to the cluster (or
    starts a local Ray, shut down at its end; a ``ray.init`` made before is used as it is).

    Parameters
    ----------
    address, workers
        As in :class:`RayExecutor`.
    in_flight : int, optional
        Tasks submitted at a time (default :data:`IN_FLIGHT_PER_CPU` x the cluster's CPUs).
    announce : callable, optional
        Called with a line describing the cluster once connected.
    option : str
        The name of the address option in error messages.
    """

    name = "ray"
    serial = False

    def __init__(
        self,
        *,
        address: str | None = None,
        workers: int | None = None,
        in_flight: int | None = None,
        announce: Callable[[str], None] | None = None,
        option: str = "--address",
    ) -> None:
        self.address, self.workers, self.in_flight = address, workers, in_flight
        self.announce, self.option = announce, option
        self.cluster: RayCluster | None = None

    def map_unordered(
        self, fn: Callable[[Any, Any], Any], items: Sequence[Any], *, shared: Any = None
    ) -> Iterator[tuple[int, Any]]:
        """``(i, fn(items[i], shared))`` as each Ray task finishes."""
        if not items:
            return
        ray = import_ray()
        with connect_ray(self.address, self.workers, option=self.option) as cluster:
            self.cluster = cluster
            if self.announce:
                self.announce(cluster.describe(self.address))
            remote = ray.remote(
                max_retries=MAX_RETRIES, num_cpus=1, runtime_env={"env_vars": dict(WORKER_ENV)}
            )(_ray_call)
            refs_shared = [put_private(ray, shared)] if shared is not None else []
            limit = self.in_flight or IN_FLIGHT_PER_CPU * cluster.cpus
            yield from _ray_results(
                ray, lambda pair: remote.remote(fn, pair[1], refs_shared), iter(enumerate(items)), limit
            )


def _ray_results(
    ray: Any, submit: Callable[[tuple[int, Any]], Any], it: Iterator[tuple[int, Any]], limit: int
) -> Iterator[tuple[int, Any]]:
    """Keep ``limit`` tasks in flight; yield ``(index, result)`` as they finish; cancel the
    tasks in flight on an error, Ctrl-C or when the consumer stops early."""
    in_flight: dict[Any, tuple[int, Any]] = {}
    try:
        _fill(in_flight, it, limit, submit)
        while in_flight:
            refs = list(in_flight)
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)  # all done now
            if not ready:
                ready, _ = ray.wait(refs, num_returns=1, timeout=POLL_S)
            for ref in ready:
                index, _ = in_flight.pop(ref)
                yield index, _get(ray, ref)
            _fill(in_flight, it, limit, submit)
    except BaseException:
        for ref in in_flight:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise


def ray_map(
    fn: Callable[[Any, Any], Any],
    items: Sequence[Any],
    *,
    shared: Any = None,
    address: str | None = None,
    workers: int | None = None,
    option: str = "address",
) -> list[Any]:
    """``[fn(item, shared) for item in items]`` as Ray tasks, in item order
    (:class:`RayMapExecutor`)."""
    from prediction.parallel import map_ordered

    executor = RayMapExecutor(address=address, workers=workers, option=option)
    return map_ordered(executor, fn, items, shared=shared)


def _get(ray: Any, ref: Any) -> Any:
    """The result of a finished task: its own exception when it raised; a
    :class:`BackendError` when its worker died every time Ray ran it."""
    try:
        return pickle.loads(ray.get(ref))
    except ray.exceptions.RayTaskError as exc:
        if isinstance(exc.cause, Exception):
            raise exc.cause from None
        raise
    except ray.exceptions.TaskCancelledError:
        raise KeyboardInterrupt from None
    except ray.exceptions.RayError as exc:
        lines = str(exc).strip().splitlines()
        raise BackendError(
            f"a Ray task failed {MAX_RETRIES + 1} times ({type(exc).__name__}: {lines[0] if lines else ''})"
        ) from None


# ---------------------------------------------------------------------------- choice
def check_backend(backend: str, address: str | None = None) -> None:
    """Fail before any work on a bad ``--backend``/``--address`` or a missing Ray.

    Raises
    ------
    BackendError
        Unknown backend, ``--address`` without ``--backend ray``, or Ray not installed.
    """
    if backend not in BACKENDS:
        raise BackendError(f"--backend must be one of {list(BACKENDS)}, got {backend!r}")
    if backend != "ray" and address is not None:
        raise BackendError(f"--address {address}: only used with --backend ray")
    if backend == "ray":
        import_ray()


def make_executor(
    backend: str = "local",
    *,
    workers: int = 1,
    address: str | None = None,
    shared: Mapping[str, Any] | None = None,
    task_fn: TaskFn | None = None,
    announce: Callable[[str], None] | None = None,
) -> Executor:
    """The executor of ``backend`` (``local`` or ``ray``), checked (:func:`check_backend`).

    ``workers`` is the pool size (local) or the local Ray's CPUs (ray without ``address``).
    """
    check_backend(backend, address)
    if backend == "local":
        return LocalExecutor(workers, task_fn=task_fn)
    return RayExecutor(address=address, workers=workers, shared=shared, task_fn=task_fn, announce=announce)


def map_executor(
    backend: str = "local",
    *,
    workers: int = 1,
    address: str | None = None,
    announce: Callable[[str], None] | None = None,
) -> TaskExecutor:
    """The :class:`prediction.parallel.TaskExecutor` of ``backend`` for the evaluation and the
    fold fits, checked (:func:`check_backend`).

    ``local``: this process (``workers <= 1``) or a pool of ``workers`` processes
    (:func:`prediction.parallel.local_executor`); ``ray``: :class:`RayMapExecutor` on the
    cluster at ``address``, or on a local Ray with ``workers`` CPUs started for each run.
    """
    check_backend(backend, address)
    if backend == "local":
        return local_executor(workers)
    return RayMapExecutor(address=address, workers=workers, announce=announce)


def stderr_line(text: str) -> None:
    """Print ``text`` on stderr (the command line's ``announce``)."""
    print(text, file=sys.stderr)
