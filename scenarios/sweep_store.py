"""Sweep tasks and their folder: the run manifest and the episode rows streamed as they finish.

A sweep is a list of :class:`Task` (scenario, predictor, seed, planner options), each with a
stable string key (:func:`task_key`); the order of :func:`sweep_tasks` is the deterministic
order every result is sorted by. Nothing here knows how tasks are executed: any backend (this
process, a process pool, a Ray cluster: :mod:`scenarios.backends`) runs tasks, hands each
finished row to :meth:`EpisodeStore.append` in one process, and reads
:meth:`EpisodeStore.finished` (or :meth:`EpisodeStore.finished_keys`) to skip the tasks
already done.

A sweep folder holds

- ``manifest.json`` (:data:`MANIFEST`, written atomically before the first episode and at the
  end): format ``pedmpc-sweep/1``, the command, the package version, the scenarios (name and
  content hash), predictors, seeds, planner options, the number of tasks, the start time, the
  status (``running``, ``interrupted``, ``complete``; a study run on some of its shards:
  ``partial``), the episodes done and failed, the wall time and one entry per invocation in
  ``runs`` (with the ``backend`` it ran on: not part of the sweep's identity, so a sweep started
  on one backend resumes on another);
- ``episodes.jsonl`` (:data:`EPISODES`): one JSON object per finished task and line, appended,
  flushed and fsync'd as it finishes: ``key``, ``scenario``, ``predictor``, ``seed``,
  ``planner_options``, ``status`` (``ok`` or ``error``), ``error`` (``"Type: message"`` or
  ``""``) and, for ``ok`` rows, every metric of :func:`scenarios.sweep.run_one`. Non-finite
  floats are written as ``NaN``/``Infinity`` (Python's JSON extension) so that a row reads back
  exactly; a half-written last line (a crash) is ignored and cut before the next append.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from importlib import metadata
from pathlib import Path
from typing import IO, Any

import numpy as np

from scenarios.outputs import OutputError, atomic_write_text
from scenarios.spec import Scenario, scenario_content

MANIFEST = "manifest.json"
"""File name of the run manifest in a sweep folder."""

EPISODES = "episodes.jsonl"
"""File name of the streamed episode rows in a sweep folder."""

MANIFEST_FORMAT = "pedmpc-sweep/1"
EMPTY_SUFFIX = "[empty]"
"""Name suffix of a scenario's pedestrian-free reference run."""

RESUME_KEYS = ("scenarios", "predictors", "seeds", "planner_options")
"""Manifest keys that must match for ``--resume``."""


def task_key(
    scenario: str, predictor: str, seed: int, planner_options: Mapping[str, Any] | None = None
) -> str:
    """Stable string key of a task: compact JSON ``[scenario, predictor, seed, {options}]``."""
    opts = dict(sorted((planner_options or {}).items()))
    return json.dumps([str(scenario), str(predictor), int(seed), opts], separators=(",", ":"))


@dataclass(frozen=True)
class Task:
    """One episode of a sweep.

    Attributes
    ----------
    scenario : Scenario
        The scenario (a reference run's name ends in :data:`EMPTY_SUFFIX`).
    predictor : str
        A name of :data:`scenarios.predictors.PREDICTOR_NAMES`.
    seed : int
    planner_options : tuple of (str, value)
        ``MPCConfig`` overrides, sorted by name (hashable).
    """

    scenario: Scenario
    predictor: str
    seed: int
    planner_options: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> str:
        """The task's stable string key (:func:`task_key`)."""
        return task_key(self.scenario.name, self.predictor, self.seed, dict(self.planner_options))

    @property
    def is_reference(self) -> bool:
        """True for a pedestrian-free reference run."""
        return self.scenario.name.endswith(EMPTY_SUFFIX)


def empty_scenario(scenario: Scenario) -> Scenario:
    """``scenario`` without pedestrians, named ``<name>[empty]`` (the time reference)."""
    return replace(scenario, name=f"{scenario.name}{EMPTY_SUFFIX}", pedestrians=())


def sweep_tasks(
    scenarios: Sequence[Scenario],
    predictors: Sequence[str],
    seeds: Iterable[int],
    planner_options: Mapping[str, Any] | None = None,
) -> list[Task]:
    """Every task of a sweep in its deterministic order.

    Scenario-major, then predictor, then seed; then one reference run per scenario (its
    pedestrian-free copy with predictor ``none`` and seed 0).
    """
    opts = tuple(sorted((planner_options or {}).items()))
    seeds = [int(s) for s in seeds]
    tasks = [Task(sc, p, s, opts) for sc in scenarios for p in predictors for s in seeds]
    return tasks + [Task(empty_scenario(sc), "none", 0, opts) for sc in scenarios]


def scenario_hash(scenario: Scenario) -> str:
    """First 16 hex digits of the SHA-256 of the scenario's content (every field, canonical JSON).

    A changed value in a scenario file changes the hash; comments and key order do not.
    """
    text = json.dumps(scenario_content(scenario), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def plain(obj: Any) -> Any:
    """``obj`` with numpy scalars as Python numbers and tuples as lists (NaN/inf kept)."""
    if isinstance(obj, Mapping):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    return obj


def package_version() -> str:
    """The installed ``pedmpc`` version (``"unknown"`` when it is not installed)."""
    try:
        return metadata.version("pedmpc")
    except metadata.PackageNotFoundError:
        return "unknown"


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


class EpisodeStore:
    """Append-only JSON-lines file of finished task rows (``episodes.jsonl``).

    Parameters
    ----------
    path : str or Path
        The ``.jsonl`` file (created on the first append).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fh: IO[str] | None = None

    def iter_rows(self) -> Iterator[dict[str, Any]]:
        """Every stored line that is a row, in file order, read one line at a time.

        Lines that are not a JSON object with a ``key`` (a half-written last line) are skipped;
        a key may come more than once (a failed task run again): the last line is its row.
        """
        if not self.path.is_file():
            return
        with self.path.open(encoding="utf-8") as fh:
            for line in fh:
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(row, dict) and isinstance(row.get("key"), str):
                    yield row

    def rows(self) -> dict[str, dict[str, Any]]:
        """Every stored row by task key (a later line of a key replaces an earlier one).

        Lines that are not a JSON object with a ``key`` (a half-written last line) are skipped.
        """
        return {row["key"]: row for row in self.iter_rows()}

    def finished(self, keys: Iterable[str] | None = None) -> dict[str, dict[str, Any]]:
        """Rows with status ``ok`` by key (only ``keys`` when given): the tasks not to rerun.

        Failed tasks (status ``error``) are not finished: a resumed sweep runs them again.
        """
        wanted = None if keys is None else set(keys)
        return {
            k: r
            for k, r in self.rows().items()
            if r.get("status") == "ok" and (wanted is None or k in wanted)
        }

    def finished_keys(self) -> set[str]:
        """Keys whose last row has status ``ok``, without keeping the rows (big sweeps)."""
        done: set[str] = set()
        for row in self.iter_rows():
            if row.get("status") == "ok":
                done.add(row["key"])
            else:
                done.discard(row["key"])
        return done

    def clear(self) -> None:
        """Start an empty file (``--overwrite``)."""
        self.close()
        self.path.write_text("")

    def open(self) -> EpisodeStore:
        """Open for appending (creating the folder), first cutting a half-written last line."""
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.is_file():
                data = self.path.read_bytes()
                if data and not data.endswith(b"\n"):
                    with self.path.open("r+b") as fh:
                        fh.truncate(data.rfind(b"\n") + 1)
            self._fh = self.path.open("a", encoding="utf-8")
        return self

    def append(self, row: Mapping[str, Any]) -> None:
        """Write ``row`` as one line, flushed and fsync'd (opens the file if needed)."""
        self.open()
        assert self._fh is not None
        self._fh.write(json.dumps(plain(row), allow_nan=True, separators=(",", ":")) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        """Close the file (appending again reopens it)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> EpisodeStore:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


def new_manifest(
    command: str,
    scenarios: Sequence[Scenario],
    predictors: Sequence[str],
    seeds: Sequence[int],
    planner_options: Mapping[str, Any] | None,
    n_tasks: int,
    *,
    backend: str = "local",
) -> dict[str, Any]:
    """The manifest of a sweep about to start (status ``running``, one entry in ``runs``).

    ``backend`` (``local`` or ``ray``) is recorded in the run's entry only: it is not part of
    the sweep's identity, so a sweep started on one backend resumes on the other.
    """
    started = _now()
    return {
        "format": MANIFEST_FORMAT,
        "command": command,
        "version": package_version(),
        "scenarios": [{"name": sc.name, "hash": scenario_hash(sc)} for sc in scenarios],
        "predictors": list(predictors),
        "seeds": [int(s) for s in seeds],
        "planner_options": plain(dict(sorted((planner_options or {}).items()))),
        "tasks": int(n_tasks),
        "started": started,
        "status": "running",
        "episodes_done": 0,
        "errors": 0,
        "wall_time_s": 0.0,
        "runs": [
            {
                "command": command,
                "version": package_version(),
                "started": started,
                "backend": backend,
                "status": "running",
                "wall_time_s": 0.0,
            }
        ],
    }


def write_manifest(folder: str | Path, manifest: Mapping[str, Any]) -> Path:
    """Write ``manifest.json`` into ``folder`` atomically (standard JSON)."""
    text = json.dumps(_json_null(manifest), indent=1, allow_nan=False) + "\n"
    return atomic_write_text(Path(folder) / MANIFEST, text)


def read_manifest(folder: str | Path, *, option: str = "--resume") -> dict[str, Any]:
    """The manifest of the sweep in ``folder``.

    Raises
    ------
    OutputError
        No ``manifest.json``, not JSON, or not a ``pedmpc-sweep/1`` manifest.
    """
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise OutputError(
            f"{option}: {folder} holds no {MANIFEST} (no sweep was started there); "
            "give the --out of the sweep to continue, or run without --resume"
        )
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise OutputError(f"{option}: {path} is not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        raise OutputError(f"{option}: {path}: 'format' must be '{MANIFEST_FORMAT}'")
    return data


def _describe(key: str, value: Any) -> str:
    """Short text of a manifest value for messages (seed ranges as ``a..b``)."""
    if (
        key == "seeds"
        and isinstance(value, list)
        and value
        and all(isinstance(s, int) for s in value)
        and value == list(range(value[0], value[-1] + 1))
    ):
        return f"seeds {value[0]}..{value[-1]} ({len(value)})"
    text = json.dumps(value)
    return text if len(text) <= 120 else text[:117] + "..."


def check_resume(
    manifest: Mapping[str, Any], requested: Mapping[str, Any], *, folder: str | Path, option: str = "--resume"
) -> list[str]:
    """Check that ``requested`` (a :func:`new_manifest`) continues the sweep of ``manifest``.

    Returns
    -------
    list of str
        Notes: a different package version is allowed (its episodes are kept; the manifest's
        ``runs`` record each invocation's version).

    Raises
    ------
    OutputError
        A key of :data:`RESUME_KEYS` differs (the message names it and both values), or a
        scenario's content changed since the sweep started (its hash).
    """
    hint = "resume with the same options, or start again with --overwrite or another --out"
    for key in RESUME_KEYS:
        old, new = manifest.get(key), plain(requested[key])
        if (
            key == "scenarios"
            and isinstance(old, list)
            and [s.get("name") for s in old] == [s["name"] for s in new]
        ):
            for o, n in zip(old, new, strict=True):
                if o.get("hash") != n["hash"]:
                    raise OutputError(
                        f"{option}: {folder}: 'scenarios': scenario '{n['name']}' changed since "
                        f"the sweep started (content hash {o.get('hash')} there, {n['hash']} "
                        f"now); {hint}"
                    )
        elif old != new:
            raise OutputError(
                f"{option}: {folder}: '{key}' differs: {_describe(key, old)} in "
                f"{MANIFEST}, {_describe(key, new)} requested; {hint}"
            )
    notes = []
    if manifest.get("version") != requested["version"]:
        notes.append(
            f"note: {option}: the sweep in {folder} was started with pedmpc "
            f"{manifest.get('version')}, this is pedmpc {requested['version']}; its "
            f"episodes are kept ({MANIFEST} records each run's version)"
        )
    return notes


def resumed_manifest(manifest: Mapping[str, Any], command: str, *, backend: str = "local") -> dict[str, Any]:
    """``manifest`` set running again, with a new entry in ``runs`` for this invocation."""
    out = dict(manifest)
    out["status"] = "running"
    out["runs"] = [
        *manifest.get("runs", []),
        {
            "command": command,
            "version": package_version(),
            "started": _now(),
            "backend": backend,
            "status": "running",
            "wall_time_s": 0.0,
        },
    ]
    return out


def finish_manifest(
    manifest: Mapping[str, Any],
    status: str,
    wall_time_s: float,
    rows: Iterable[Mapping[str, Any]] = (),
    *,
    counts: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """``manifest`` with its final ``status``, the episodes done and failed, and this run's
    wall time [s].

    The counts come from ``rows`` (read once, not kept), or are given as ``counts`` =
    ``(episodes_done, errors)`` (a big study counts them from its ``episodes.jsonl``).
    """
    if counts is None:
        ok = errors = 0
        for r in rows:
            ok += r.get("status") == "ok"
            errors += r.get("status") == "error"
        counts = (ok, errors)
    out = dict(manifest)
    runs = [dict(r) for r in manifest.get("runs", [])] or [{}]
    runs[-1].update(status=status, wall_time_s=float(wall_time_s))
    out.update(
        status=status,
        runs=runs,
        episodes_done=int(counts[0]),
        errors=int(counts[1]),
        wall_time_s=float(sum(r.get("wall_time_s", 0.0) for r in runs)),
    )
    return out


def _json_null(obj: Any) -> Any:
    """``plain(obj)`` with NaN and infinities as None (standard JSON)."""
    obj = plain(obj)
    if isinstance(obj, dict):
        return {k: _json_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_null(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
