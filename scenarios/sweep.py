"""Seeded sweeps of closed-loop episodes over scenarios x predictors, and their comparison table.

:func:`run_sweep` runs every ``(scenario, predictor, seed)`` (optionally on several processes,
each building its planner once), plus one pedestrian-free reference run per scenario (the same
ego task on an empty intersection). The work is a list of tasks
(:func:`scenarios.sweep_store.sweep_tasks`) run by :func:`run_tasks`, which can stream each
finished row to ``episodes.jsonl`` (:class:`scenarios.sweep_store.EpisodeStore`), skip the rows
already done (resume), record a failed episode as a row with ``status="error"`` and stop
cleanly on Ctrl-C (:class:`SweepInterrupted`), on this machine's processes or on a Ray cluster
(``backend="ray"``, :mod:`scenarios.backends`; the same rows and table). :func:`summarize`
aggregates per predictor (and per scenario): collision rate, minimum-clearance percentiles,
mean time to goal and its ratio to the empty run, the analytic yield and occupancy references
of the same seeds, goal rate, fallback rate, solve times, failed episodes. :func:`format_table`
prints markdown; :func:`write_results` writes the files, the episodes from a list or streamed
from a store.

:func:`run_sweep` and :func:`run_tasks` return every row (a list in memory). The command line
(``pedmpc scenario sweep``) instead runs a plain sweep as the one-option-set study of its
grid (:func:`scenarios.study.grid_study`, :func:`scenarios.study.stream_study`): its memory
does not grow with the sweep.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import sys
import textwrap
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from prediction.errors import ParameterError
from scenarios.backends import Executor, make_executor, shared_data, stderr_line
from scenarios.outputs import atomic_path
from scenarios.spec import Scenario, load_scenario
from scenarios.sweep_store import EMPTY_SUFFIX, EpisodeStore, Task, empty_scenario, plain, sweep_tasks

_WORKER_PLANNERS: dict[tuple, Any] = {}


def _planner(options: tuple[tuple[str, Any], ...] = ()) -> Any:
    """This process's planner for ``options`` (``MPCConfig`` overrides), built once."""
    try:
        hash(options)
    except TypeError:
        raise ParameterError(f"planner options must have hashable values, got {dict(options)}") from None
    if options not in _WORKER_PLANNERS:
        from scenarios.closed_loop import default_planner

        _WORKER_PLANNERS[options] = default_planner(**dict(options))
    return _WORKER_PLANNERS[options]


def run_one(
    scenario: Scenario | str, predictor: str, seed: int, planner_options: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One episode's result row: scenario, predictor, seed and every metric.

    ``planner_options`` override ``MPCConfig`` fields of the default planner.
    """
    from scenarios.closed_loop import check_expectations, episode_tracks, run_episode
    from scenarios.yield_reference import yield_reference

    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    planner = _planner(tuple(sorted((planner_options or {}).items())))
    ep = run_episode(sc, predictor, planner, seed=int(seed), log_predictions=False)
    m = ep.metrics
    row = {"scenario": sc.name, "predictor": predictor, "seed": int(seed)}
    row.update({k: v for k, v in m.to_dict().items() if k != "min_clearance_per_pedestrian"})
    row["fallback_rate"] = m.fallback_count / max(1, m.n_steps)
    row["expectations_failed"] = "; ".join(check_expectations(m, sc.expect))
    # analytic references of the same seed (no acceleration limits): yielding at every zebra,
    # and only keeping clear of pedestrians near the ego's corridor (scenarios.yield_reference)
    tracks = episode_tracks(sc, int(seed))
    row["yield_time"] = yield_reference(sc, int(seed), tracks=tracks).time_to_goal
    row["occupancy_time"] = yield_reference(sc, int(seed), tracks=tracks, still_speed=math.inf).time_to_goal
    return row


def check_planner_options(planner_options: Mapping[str, Any] | None) -> None:
    """Fail now (not in a worker) on a bad ``MPCConfig`` override: builds this process's planner.

    Raises
    ------
    ParameterError
        An unknown option, an unhashable value or a value out of range.
    """
    _planner(tuple(sorted(dict(planner_options or {}).items())))


def run_task(task: Task) -> dict[str, Any]:
    """The stored row of one task: its key, ``status`` and either the metrics or the error.

    Any exception of :func:`run_one` becomes a row with ``status="error"`` and
    ``error="Type: message"``; an interrupt (``KeyboardInterrupt``, or an error raised while
    this process is stopping on Ctrl-C) is raised, not recorded.
    """
    try:
        row = run_one(task.scenario, task.predictor, task.seed, dict(task.planner_options))
    except Exception as exc:
        if _STOP.is_set():
            raise KeyboardInterrupt from exc
        return _error_row(task, exc)
    return plain({**_task_fields(task), "status": "ok", "error": "", **row})


def _task_fields(task: Task) -> dict[str, Any]:
    """The leading fields of a task's row: ``key``, ``scenario``, ``predictor``, ``seed``,
    ``planner_options``."""
    return {
        "key": task.key,
        "scenario": task.scenario.name,
        "predictor": task.predictor,
        "seed": int(task.seed),
        "planner_options": dict(task.planner_options),
    }


def _error_row(task: Task, exc: BaseException | str) -> dict[str, Any]:
    """The row of a failed task (an exception in :func:`run_one`, or a crashed worker; a text is
    the ``"Type: message"`` itself)."""
    text = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
    return plain({**_task_fields(task), "status": "error", "error": text})


def empty_reference(scenario: Scenario) -> float:
    """Time to goal [s] of the scenario's ego task without pedestrians (seed 0)."""
    return float(run_one(empty_scenario(scenario), "none", 0)["time_to_goal"])


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by Ctrl-C (SIGINT); the rows finished so far are kept.

    Attributes
    ----------
    rows : list of dict
        The finished rows (including those passed as ``done``), in task order.
    total : int
        Number of tasks of the sweep.
    """

    def __init__(self, rows: list[dict[str, Any]], total: int) -> None:
        super().__init__(f"interrupted: {len(rows)} of {total} episodes done")
        self.rows, self.total = rows, total


_STOP = threading.Event()


@contextlib.contextmanager
def _stop_on_sigint(message: str) -> Iterator[threading.Event]:
    """Turn the first Ctrl-C into a stop request (printing ``message``); the second raises.

    Outside the main thread signals cannot be caught: Ctrl-C then raises as usual.
    """
    _STOP.clear()
    if threading.current_thread() is not threading.main_thread():
        yield _STOP
        return

    def handler(signum: int, frame: Any) -> None:
        if _STOP.is_set():
            raise KeyboardInterrupt
        _STOP.set()
        if message:
            sys.stderr.write(f"\n{message}\n")

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield _STOP
    finally:
        signal.signal(signal.SIGINT, previous)
        _STOP.clear()


def execute(
    executor: Executor,
    tasks: Iterable[Task],
    record: Callable[[dict[str, Any]], None],
    *,
    total: int,
    initial: int = 0,
    progress: bool = True,
) -> None:
    """Run ``tasks`` on ``executor`` with a progress bar fed by the recorded rows.

    Parameters
    ----------
    executor : Executor
        From :func:`scenarios.backends.make_executor`.
    tasks : iterable of Task
        The tasks to run (read lazily).
    record : callable
        Called with each finished row in this process (the bar counts its calls).
    total, initial : int
        The bar's length and starting count (tasks already done).
    progress : bool
        Show the tqdm bar (on stderr).

    Raises
    ------
    KeyboardInterrupt
        Ctrl-C: the first one stops (a serial executor after its running episode, a pool or
        Ray at once), a second one during a serial episode stops at once.
    """
    from tqdm import tqdm

    bar = tqdm(total=total, initial=initial, desc="episodes", disable=not progress, unit="ep")

    def counted(row: dict[str, Any]) -> None:
        record(row)
        bar.update()

    try:
        with _stop_on_sigint(_SERIAL_STOP_NOTE if executor.serial else "") as stop:
            executor.run(tasks, counted, stop)
    finally:
        bar.close()


def run_tasks(
    tasks: Sequence[Task],
    *,
    workers: int = 1,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    stream_to: str | Path | None = None,
    done: Mapping[str, dict[str, Any]] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> list[dict[str, Any]]:
    """Run the tasks not in ``done``; every task's row, in task order.

    Parameters
    ----------
    tasks : sequence of Task
        From :func:`scenarios.sweep_store.sweep_tasks` (keys must be unique).
    workers : int
        Processes (1: this process); with ``backend="ray"`` and no ``address``, the CPUs of
        the local Ray started for the run.
    progress : bool
        A tqdm progress bar (on stderr), starting at the number of ``done`` tasks.
    on_row : callable, optional
        Called with each new row as it arrives.
    stream_to : str or Path, optional
        ``episodes.jsonl`` to append each new row to as it arrives (flushed and fsync'd).
    done : mapping of str to dict, optional
        Rows already finished by task key (:meth:`EpisodeStore.finished`): not run again,
        returned with the others.
    backend, address
        ``"local"`` or ``"ray"`` (:mod:`scenarios.backends`), and the Ray cluster (``"auto"``,
        ``"host:6379"``, ``"ray://host:10001"``; None: a local Ray with ``workers`` CPUs).

    Raises
    ------
    SweepInterrupted
        Ctrl-C: the first one stops (the serial path after its running episode, the pool and
        Ray at once), a second one during a serial episode stops at once.
    BackendError
        An unknown backend, ``address`` without Ray, Ray not installed or not reachable.
    """
    keys = _unique_keys(tasks)
    rows = {k: plain(done[k]) for k in keys if done and k in done}
    pending = [t for t in tasks if t.key not in rows]
    executor = _executor(backend, pending, workers, address)
    store = EpisodeStore(stream_to).open() if stream_to is not None else None  # fails before work
    try:
        if pending:  # nothing to run: no pool, no Ray started
            execute(
                executor,
                pending,
                _recorder(rows, store, on_row),
                total=len(tasks),
                initial=len(rows),
                progress=progress,
            )
    except KeyboardInterrupt:
        raise SweepInterrupted([rows[k] for k in keys if k in rows], len(tasks)) from None
    finally:
        if store is not None:
            store.close()
    return [rows[k] for k in keys]


def _unique_keys(tasks: Sequence[Task]) -> list[str]:
    """The tasks' keys; ParameterError when one comes twice."""
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ParameterError("sweep tasks must be unique: a scenario, predictor or seed is listed twice")
    return keys


def _recorder(
    rows: dict[str, dict[str, Any]],
    store: EpisodeStore | None,
    on_row: Callable[[dict[str, Any]], None] | None,
) -> Callable[[dict[str, Any]], None]:
    """The ``record`` of :func:`run_tasks`: each task's first row kept in ``rows``, appended to
    ``store`` and passed to ``on_row`` (a second row of a task, e.g. a retry's, is ignored)."""

    def record(row: dict[str, Any]) -> None:
        if row["key"] in rows:
            return
        if store is not None:
            store.append(row)
        rows[row["key"]] = row
        if on_row:
            on_row(row)

    return record


def _executor(backend: str, pending: Sequence[Task], workers: int, address: str | None) -> Executor:
    """The executor of ``backend`` for ``pending`` (a local pool no larger than the work)."""
    if backend == "ray":
        shared = shared_data(
            {t.scenario.name: t.scenario for t in pending}.values(), {t.predictor for t in pending}
        )
        return make_executor("ray", workers=workers, address=address, shared=shared, announce=stderr_line)
    return make_executor(backend, workers=min(workers, max(1, len(pending))), address=address)


_SERIAL_STOP_NOTE = "Ctrl-C: stopping after the running episode (press again to stop at once)"


def split_references(rows: Sequence[dict[str, Any]]) -> tuple[list[dict[str, Any]], dict[str, float]]:
    """The episode rows without the reference runs, and the references' time to goal [s].

    Failed reference runs are left out of both.
    """
    empty = {
        r["scenario"][: -len(EMPTY_SUFFIX)]: float(r["time_to_goal"])
        for r in rows
        if r["scenario"].endswith(EMPTY_SUFFIX) and r.get("status", "ok") == "ok"
    }
    return [r for r in rows if not r["scenario"].endswith(EMPTY_SUFFIX)], empty


def run_sweep(
    scenarios: Sequence[Scenario],
    predictors: Sequence[str],
    seeds: Sequence[int],
    *,
    workers: int = 1,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    planner_options: dict[str, Any] | None = None,
    stream_to: str | Path | None = None,
    done: Mapping[str, dict[str, Any]] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> tuple[list[dict[str, Any]], dict[str, float]]:
    """Run the sweep; returns the result rows and the empty-run time to goal per scenario [s].

    Parameters
    ----------
    scenarios : sequence of Scenario
    predictors : sequence of str
        Names from :data:`scenarios.predictors.PREDICTOR_NAMES`.
    seeds : sequence of int
        Every scenario and predictor runs on the same seeds (paired comparison).
    workers, progress, on_row, stream_to, done, backend, address
        As in :func:`run_tasks` (``backend="ray"``: on a Ray cluster, same rows).
    planner_options : dict, optional
        ``MPCConfig`` overrides for every episode (e.g. ``{"confidence": 0.95}``), checked
        here before any episode runs.

    Returns
    -------
    rows : list of dict
        One row per scenario x predictor x seed in task order (:func:`sweep_tasks`); a failed
        episode's row has ``status="error"`` and its ``error`` text instead of the metrics.
    empty : dict of str to float
        Time to goal [s] of each scenario's pedestrian-free reference run.

    Raises
    ------
    SweepInterrupted
        On Ctrl-C, with the rows finished so far.
    """
    opts = dict(planner_options or {})
    check_planner_options(opts)
    tasks = sweep_tasks(scenarios, predictors, seeds, opts)
    rows = run_tasks(
        tasks,
        workers=workers,
        progress=progress,
        on_row=on_row,
        stream_to=stream_to,
        done=done,
        backend=backend,
        address=address,
    )
    return split_references(rows)


def summarize(
    rows: Sequence[dict[str, Any]], empty: dict[str, float], *, by_scenario: bool = False
) -> list[dict[str, Any]]:
    """Aggregate rows per predictor (and scenario): one summary dict each.

    Keys: ``predictor``, ``scenario`` (``"all"`` unless ``by_scenario``), ``episodes`` (that
    ran, failed ones excluded), ``errors`` (rows with ``status="error"``, left out of every
    metric), ``collision_rate``, ``clearance_p5/p50/min`` [m] (per-episode minimum clearance),
    ``time_to_goal_mean`` [s] (over episodes reaching the goal), ``time_ratio_empty`` (mean of
    each episode's time to goal over its scenario's empty run), ``yield_ratio_empty`` and
    ``occupancy_ratio_empty`` (the same ratio for the analytic references of
    :mod:`scenarios.yield_reference`: a car without acceleration limits that yields at every
    zebra, and one that only keeps clear of pedestrians near its corridor), ``time_ratio_yield``
    (mean of each episode's time over its yield reference; the reference ratios leave out
    episodes whose reference is infinite, counted in ``yield_infeasible``), ``goal_rate``,
    ``fallback_rate`` (fraction of steps), ``episodes_with_fallback``, ``solve_ms_median``,
    ``solve_ms_p95``, ``max_decel_mean`` [m/s^2], ``real_time_factor_median``.
    Groups are sorted by scenario, then by the predictors' order of first appearance in ``rows``
    (give rows in task order for a deterministic table). Rows without ``status`` count as ok.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        key = (r["predictor"], r["scenario"] if by_scenario else "all")
        groups.setdefault(key, []).append(r)
    out = []
    for (pred, scen), rs in groups.items():
        ok = [r for r in rs if r.get("status", "ok") == "ok"]
        metrics = _aggregate(ok, empty) if ok else dict.fromkeys(_METRICS, math.nan)
        out.append(
            {"predictor": pred, "scenario": scen, "episodes": len(ok), "errors": len(rs) - len(ok), **metrics}
        )
    order = {p: i for i, p in enumerate(dict.fromkeys(r["predictor"] for r in rows))}
    out.sort(key=lambda d: (d["scenario"], order[d["predictor"]]))
    return out


_METRICS = (
    "collision_rate",
    "clearance_min",
    "clearance_p5",
    "clearance_p50",
    "time_to_goal_mean",
    "time_ratio_empty",
    "yield_ratio_empty",
    "occupancy_ratio_empty",
    "time_ratio_yield",
    "yield_infeasible",
    "goal_rate",
    "fallback_rate",
    "episodes_with_fallback",
    "solve_ms_median",
    "solve_ms_p95",
    "max_decel_mean",
    "real_time_factor_median",
)


def _aggregate(rs: list[dict[str, Any]], empty: dict[str, float]) -> dict[str, Any]:
    """The metrics of :func:`summarize` over the (non-empty) successful rows ``rs``."""
    clear = np.array([r["min_clearance"] for r in rs], float)
    clear = np.where(np.isfinite(clear), clear, np.nan)
    seen = bool(np.isfinite(clear).any())
    reached = [r for r in rs if r["goal_reached"]]
    ratios = [
        r["time_to_goal"] / empty[r["scenario"]]
        for r in reached
        if r["scenario"] in empty and empty[r["scenario"]] > 0
    ]
    steps = sum(r["n_steps"] for r in rs)

    def bound_ratio(key: str) -> float:
        vals = [
            r[key] / empty[r["scenario"]]
            for r in rs
            if math.isfinite(r.get(key, math.nan)) and empty.get(r["scenario"], 0) > 0
        ]
        return float(np.mean(vals)) if vals else math.nan

    over_yield = [
        r["time_to_goal"] / r["yield_time"]
        for r in reached
        if math.isfinite(r.get("yield_time", math.nan)) and r["yield_time"] > 0
    ]
    return {
        "collision_rate": float(np.mean([r["collision"] for r in rs])),
        "clearance_min": float(np.nanmin(clear)) if seen else math.nan,
        "clearance_p5": float(np.nanpercentile(clear, 5)) if seen else math.nan,
        "clearance_p50": float(np.nanpercentile(clear, 50)) if seen else math.nan,
        "time_to_goal_mean": (float(np.mean([r["time_to_goal"] for r in reached])) if reached else math.nan),
        "time_ratio_empty": float(np.mean(ratios)) if ratios else math.nan,
        "yield_ratio_empty": bound_ratio("yield_time"),
        "occupancy_ratio_empty": bound_ratio("occupancy_time"),
        "time_ratio_yield": float(np.mean(over_yield)) if over_yield else math.nan,
        "yield_infeasible": sum(not math.isfinite(r.get("yield_time", 0.0)) for r in rs),
        "goal_rate": len(reached) / len(rs),
        "fallback_rate": sum(r["fallback_count"] for r in rs) / max(1, steps),
        "episodes_with_fallback": float(np.mean([r["fallback_count"] > 0 for r in rs])),
        "solve_ms_median": float(np.median([r["solve_ms_median"] for r in rs])),
        "solve_ms_p95": float(np.median([r["solve_ms_p95"] for r in rs])),
        "max_decel_mean": float(np.mean([r["max_decel"] for r in rs])),
        "real_time_factor_median": float(np.median([r["real_time_factor"] for r in rs])),
    }


COLUMNS = (
    ("scenario", "scenario", "{}"),
    ("predictor", "predictor", "{}"),
    ("episodes", "n", "{}"),
    ("errors", "errors", "{}"),
    ("collision_rate", "collision rate", "{:.3f}"),
    ("clearance_min", "min clr [m]", "{:.2f}"),
    ("clearance_p5", "clr p5 [m]", "{:.2f}"),
    ("clearance_p50", "clr p50 [m]", "{:.2f}"),
    ("time_to_goal_mean", "T goal [s]", "{:.2f}"),
    ("time_ratio_empty", "T / T_empty", "{:.3f}"),
    ("yield_ratio_empty", "T_yield / T_empty", "{:.3f}"),
    ("occupancy_ratio_empty", "T_occ / T_empty", "{:.3f}"),
    ("time_ratio_yield", "T / T_yield", "{:.3f}"),
    ("yield_infeasible", "no T_yield", "{}"),
    ("goal_rate", "goal rate", "{:.3f}"),
    ("fallback_rate", "fallback rate", "{:.4f}"),
    ("episodes_with_fallback", "ep. w/ fallback", "{:.2f}"),
    ("solve_ms_median", "solve ms p50", "{:.1f}"),
    ("solve_ms_p95", "solve ms p95", "{:.1f}"),
)


def format_table(summary: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`summarize` output."""
    head = "| " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in COLUMNS) + "|"
    lines = [head, sep]
    for s in summary:
        cells = []
        for key, _, fmt in COLUMNS:
            v = s.get(key, 0 if key == "errors" else math.nan)
            cells.append("nan" if isinstance(v, float) and math.isnan(v) else fmt.format(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


RESULT_FILES = ("episodes.csv", "summary.csv", "sweep.json")
"""The files :func:`write_results` writes into its folder."""

Rows = Sequence[dict[str, Any]] | Callable[[], Iterable[dict[str, Any]]]
"""Rows to write: a sequence, or a function returning a fresh iterable of them at each call
(rows streamed from a store, read once per pass)."""


def write_results(
    out: str | Path,
    rows: Rows,
    summary: Sequence[dict[str, Any]],
    per_scenario: Sequence[dict[str, Any]],
    empty: dict[str, float],
    meta: dict[str, Any],
) -> list[Path]:
    """Write ``episodes.csv``, ``summary.csv`` and ``sweep.json`` into folder ``out``.

    Each file is written to a temporary name and renamed when complete. The CSV columns are
    the union of the rows' keys (a failed episode's row has no metrics: empty cells); mapping
    values (``planner_options``) are written as JSON text. In the JSON, NaN and infinite
    values are written as null. ``rows`` may be a function returning the rows afresh at each
    call: they are then streamed (read three times, never held).
    """
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [
        _write_csv(folder / "episodes.csv", rows),
        _write_csv(folder / "summary.csv", list(summary) + list(per_scenario)),
    ]
    doc = {"meta": meta, "empty_time_to_goal": empty, "summary": summary, "per_scenario": per_scenario}
    paths.append(_write_json_with_rows(folder / "sweep.json", doc, "episodes", rows))
    return paths


def _each(rows: Rows) -> Iterable[dict[str, Any]]:
    return rows() if callable(rows) else rows


def _write_csv(path: Path, data: Rows) -> Path:
    """``data`` as CSV at ``path`` (atomically; columns: the union of the keys, in order)."""
    fields = list(dict.fromkeys(k for d in _each(data) for k in d))
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        if fields:
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            w.writerows(
                {k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in d.items()}
                for d in _each(data)
            )
    return path


def _write_json_with_rows(path: Path, doc: dict[str, Any], key: str, rows: Rows) -> Path:
    """``{**doc, key: rows}`` as indented standard JSON (as ``json.dumps(..., indent=1)``),
    the rows written one at a time."""
    head = json.dumps(_json_safe({**doc, key: []}), indent=1, allow_nan=False)
    tail = "[]\n}"
    assert head.endswith(tail)
    with atomic_path(path) as tmp, tmp.open("w") as fh:
        fh.write(head[: -len(tail)])
        first = True
        for row in _each(rows):
            text = json.dumps(_json_safe(row), indent=1, allow_nan=False)
            fh.write(("[\n" if first else ",\n") + textwrap.indent(text, "  "))
            first = False
        fh.write(tail + "\n" if first else "\n ]\n}\n")
    return path


def _json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars as Python numbers and NaN/inf as None (standard JSON)."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


write_csv = _write_csv
json_safe = _json_safe


def default_workers() -> int:
    """Worker processes for sweeps: the number of CPUs (at most 4)."""
    return max(1, min(4, os.cpu_count() or 1))
