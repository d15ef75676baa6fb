"""Declared studies: grids of sweep tasks in a TOML file, generated lazily, run in shards.

A study file (schema ``pedmpc-study/1``)::

    schema = "pedmpc-study/1"
    name = "confidence-grid"                  # optional (default: the file's stem)
    description = "..."                       # optional
    scenarios = ["tag:crossing", "jaywalker"] # library names, tag:TAG, or scenario files
    predictors = ["lqr", "cv", "none", "oracle"]
    shard_size = 1000                         # tasks per shard (optional, default 1000)

    [seeds]                                   # seeds start .. start + count - 1
    start = 0
    count = 200

    [planner]                                 # optional: MPCConfig overrides; a list is
    confidence = [0.95, 0.99]                 # a grid axis, a single value is fixed
    chance_form = ["halfplane", "ellipse"]

Every key is checked: an unknown key, a wrong type or an empty list is refused naming the file,
the table and the key (:class:`StudyError`). Scenario files are found relative to the study
file.

The tasks are the cartesian product in a fixed order: planner option set (the grid over the
sorted option names, each axis in its listed order) -> scenario -> predictor -> seed, then,
per option set, one pedestrian-free reference run per scenario (as
:func:`scenarios.sweep_store.sweep_tasks`, whose keys they share). :meth:`Study.task` computes
task ``i`` from its index and :meth:`Study.index_of` the index from a key, so a study of any
size is never held as a list: :meth:`Study.tasks` is a generator, a shard is a range of
``shard_size`` consecutive indices, and the driver keeps one byte per task (done or not).

:func:`stream_study` runs the shards' tasks that the sweep folder's ``episodes.jsonl`` has not
finished, on any executor (:mod:`scenarios.backends`), appending each row as it arrives;
:func:`summarize_study` streams the file back into fixed-size columns (a few fields per task)
and summarizes per option set, in task order, with :func:`scenarios.sweep.summarize`: the
same table whatever the backend, the workers or the completion order.
"""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from prediction.errors import PedmpcError
from scenarios.errors import describe
from scenarios.spec import Scenario
from scenarios.sweep_store import EMPTY_SUFFIX, EpisodeStore, Task, empty_scenario, new_manifest, plain

STUDY_SCHEMA = "pedmpc-study/1"
DEFAULT_SHARD_SIZE = 1000
_TOP_KEYS = {"schema", "name", "description", "scenarios", "predictors", "seeds", "planner", "shard_size"}
_SEED_KEYS = {"start", "count"}


class StudyError(PedmpcError, ValueError):
    """A study file or a ``--shards`` range is invalid (names the file, table and key)."""


@dataclass(frozen=True)
class Study:
    """A declared grid of sweep tasks (see the module docstring).

    Attributes
    ----------
    name : str
    scenarios : tuple of Scenario
        Distinct names.
    predictors : tuple of str
    seed_start : int
        First seed.
    seed_count : int
        Seeds per scenario, predictor and option set (>= 1).
    planner_grid : tuple of (str, tuple)
        Option name and its values, sorted by name (empty: the default planner).
    shard_size : int
        Tasks per shard (>= 1).
    source : str
        The study file (for messages).
    """

    name: str
    scenarios: tuple[Scenario, ...]
    predictors: tuple[str, ...]
    seed_start: int = 0
    seed_count: int = 1
    planner_grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    shard_size: int = DEFAULT_SHARD_SIZE
    source: str = ""
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        where = f"study '{self.name}'"
        if not self.scenarios or not self.predictors:
            raise StudyError(f"{where}: needs at least one scenario and one predictor")
        if self.seed_count < 1 or self.shard_size < 1:
            raise StudyError(f"{where}: seed count and shard_size must be >= 1")
        names = [sc.name for sc in self.scenarios]
        for what, values in (("scenario", names), ("predictor", list(self.predictors))):
            twice = sorted({v for v in values if values.count(v) > 1})
            if twice:
                raise StudyError(f"{where}: {what}(s) {twice} listed twice")

    # ------------------------------------------------------------------ sizes
    @cached_property
    def option_sets(self) -> list[tuple[tuple[str, Any], ...]]:
        """Every planner option set, in task order (each sorted by option name)."""
        names = [n for n, _ in self.planner_grid]
        return [
            tuple(zip(names, combo, strict=True))
            for combo in itertools.product(*(v for _, v in self.planner_grid))
        ]

    @cached_property
    def _main(self) -> int:
        return len(self.scenarios) * len(self.predictors) * self.seed_count

    @property
    def tasks_per_option_set(self) -> int:
        """Episodes of one option set, its reference runs included."""
        return self._main + len(self.scenarios)

    @property
    def n_tasks(self) -> int:
        """Every task of the study."""
        return len(self.option_sets) * self.tasks_per_option_set

    @property
    def n_shards(self) -> int:
        """Number of shards of ``shard_size`` tasks (the last one may be shorter)."""
        return -(-self.n_tasks // self.shard_size)

    def shard_range(self, first: int, stop: int | None = None) -> range:
        """Task indices of shards ``first .. stop - 1`` (``stop`` None: ``first`` alone)."""
        stop = first + 1 if stop is None else stop
        return range(first * self.shard_size, min(stop * self.shard_size, self.n_tasks))

    # ------------------------------------------------------------------ tasks
    @cached_property
    def _empties(self) -> tuple[Scenario, ...]:
        return tuple(empty_scenario(sc) for sc in self.scenarios)

    def task(self, index: int) -> Task:
        """Task number ``index`` (0-based, task order)."""
        if not 0 <= index < self.n_tasks:
            raise IndexError(f"task {index} outside the study's {self.n_tasks} tasks")
        o, r = divmod(index, self.tasks_per_option_set)
        opts = self.option_sets[o]
        if r >= self._main:
            return Task(self._empties[r - self._main], "none", 0, opts)
        sp, k = divmod(r, self.seed_count)
        s, p = divmod(sp, len(self.predictors))
        return Task(self.scenarios[s], self.predictors[p], self.seed_start + k, opts)

    def tasks(self, start: int = 0, stop: int | None = None) -> Iterator[Task]:
        """Tasks ``start .. stop - 1`` in task order, one at a time."""
        stop = self.n_tasks if stop is None else min(stop, self.n_tasks)
        for i in range(max(0, start), stop):
            yield self.task(i)

    @cached_property
    def _lookup(self) -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
        scen = {sc.name: i for i, sc in enumerate(self.scenarios)}
        pred = {p: i for i, p in enumerate(self.predictors)}
        opts = {_opts_text(dict(o)): i for i, o in enumerate(self.option_sets)}
        return scen, pred, opts

    def index_of(self, key: str) -> int | None:
        """The index of the task with ``key`` (:func:`scenarios.sweep_store.task_key`), or None
        when it is not a task of this study."""
        try:
            name, predictor, seed, opts = json.loads(key)
            scen, pred, sets = self._lookup
            o = sets.get(_opts_text(opts))
            base = None if o is None else o * self.tasks_per_option_set
        except (ValueError, TypeError, AttributeError):
            return None
        if base is None or not isinstance(name, str) or not isinstance(seed, int):
            return None
        if name.endswith(EMPTY_SUFFIX):
            ref = scen.get(name[: -len(EMPTY_SUFFIX)])
            if ref is None or predictor != "none" or seed != 0:
                return None
            return base + self._main + ref
        s, p, k = scen.get(name), pred.get(predictor), seed - self.seed_start
        if s is None or p is None or not 0 <= k < self.seed_count:
            return None
        return base + (s * len(self.predictors) + p) * self.seed_count + k

    def episode_indices(self) -> Iterator[int]:
        """Indices of the episodes proper (every task but the reference runs), in task order."""
        for o in range(len(self.option_sets)):
            base = o * self.tasks_per_option_set
            yield from range(base, base + self._main)

    def done_flags(self, store: EpisodeStore) -> bytearray:
        """One byte per task: 1 when ``store``'s last row of it has status ``ok``."""
        flags = bytearray(self.n_tasks)
        for row in store.iter_rows():
            i = self.index_of(row["key"])
            if i is not None:
                flags[i] = row.get("status") == "ok"
        return flags

    def to_manifest(self) -> dict[str, Any]:
        """The study's identity in the sweep manifest: seeds and the planner grid."""
        return {
            "seeds": {"start": self.seed_start, "count": self.seed_count},
            "planner_options": {n: list(v) for n, v in self.planner_grid},
        }


def grid_study(
    scenarios: Sequence[Scenario],
    predictors: Sequence[str],
    seed_start: int,
    seed_count: int,
    planner_options: Mapping[str, Any] | None = None,
    *,
    name: str = "sweep",
) -> Study:
    """The :class:`Study` of a plain sweep: one planner option set, seeds ``seed_start ..
    seed_start + seed_count - 1``; its tasks are those of
    :func:`scenarios.sweep_store.sweep_tasks` (same order, same keys), generated lazily."""
    grid = tuple((str(k), (v,)) for k, v in sorted((planner_options or {}).items()))
    n = len(scenarios) * len(predictors) * seed_count + len(scenarios)
    return Study(
        name=name,
        scenarios=tuple(scenarios),
        predictors=tuple(predictors),
        seed_start=int(seed_start),
        seed_count=int(seed_count),
        planner_grid=grid,
        shard_size=max(1, n),
    )


def _opts_text(opts: Mapping[str, Any]) -> str:
    """Canonical text of an option set (as inside a task key)."""
    return json.dumps(dict(sorted(plain(dict(opts)).items())), separators=(",", ":"))


# ---------------------------------------------------------------------------- parsing
def load_study(path: str | Path, *, check_planner: bool = True) -> Study:
    """Read and check a study file.

    Parameters
    ----------
    path : str or Path
    check_planner : bool
        Build a planner for every option set now, so that a bad value fails here, not in a
        worker (about 0.2 s per option set).

    Raises
    ------
    StudyError
        Not readable, not TOML, an unknown key, a wrong type or value (file, table and key
        named), a scenario or predictor that does not exist, a bad planner option.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"study file '{p}' is not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"--study {p}: cannot be read ({exc})") from None
    return parse_study(data, source=str(p), default_name=p.stem, base=p.parent, check_planner=check_planner)


def parse_study(
    data: Mapping[str, Any],
    *,
    source: str = "study",
    default_name: str = "study",
    base: Path | None = None,
    check_planner: bool = True,
) -> Study:
    """A :class:`Study` from a parsed study file (see :func:`load_study`)."""
    where = f"study file '{source}'"
    if not isinstance(data, Mapping):
        raise StudyError(f"{where}: must hold a table, got {describe(data)}")
    _check_keys(f"{where} (top level)", data, _TOP_KEYS)
    if data.get("schema") != STUDY_SCHEMA:
        raise StudyError(
            f"{where} (top level): 'schema' must be '{STUDY_SCHEMA}', got {data.get('schema')!r}"
        )
    top = f"{where} (top level)"
    name = _text(top, "name", data.get("name", default_name))
    start, count = _seeds(f"{where} [seeds]", data.get("seeds"))
    grid = _planner_grid(f"{where} [planner]", data.get("planner", {}))
    study = Study(
        name=name,
        scenarios=_scenarios(top, data.get("scenarios"), base),
        predictors=_predictors(top, data.get("predictors")),
        seed_start=start,
        seed_count=count,
        planner_grid=grid,
        shard_size=_integer(top, "shard_size", data.get("shard_size", DEFAULT_SHARD_SIZE), 1),
        source=source,
        description=_text(top, "description", data.get("description", "")),
    )
    if check_planner:
        _check_option_sets(f"{where} [planner]", study)
    return study


def _check_keys(where: str, data: Mapping[str, Any], allowed: set[str]) -> None:
    unknown = sorted(map(str, set(data) - allowed))
    if unknown:
        raise StudyError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _text(where: str, key: str, value: Any) -> str:
    if not isinstance(value, str):
        raise StudyError(f"{where}: '{key}' must be a string, got {describe(value)}")
    return value


def _integer(where: str, key: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise StudyError(f"{where}: '{key}' must be an integer >= {lo}, got {describe(value)}")
    return value


def _names(where: str, key: str, value: Any) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v.strip() for v in value):
        raise StudyError(f"{where}: '{key}' must be a non-empty list of names, got {describe(value)}")
    return [v.strip() for v in value]


def _seeds(where: str, value: Any) -> tuple[int, int]:
    if not isinstance(value, Mapping):
        raise StudyError(
            f"{where}: a [seeds] table with 'start' and 'count' is required, got {describe(value)}"
        )
    _check_keys(where, value, _SEED_KEYS)
    start = value.get("start", 0)
    if isinstance(start, bool) or not isinstance(start, int) or start < 0:
        raise StudyError(f"{where}: 'start' must be an integer >= 0, got {describe(start)}")
    if "count" not in value:
        raise StudyError(f"{where}: 'count' (seeds per scenario and predictor) is required")
    return start, _integer(where, "count", value["count"], 1)


def _scenarios(where: str, value: Any, base: Path | None) -> tuple[Scenario, ...]:
    from scenarios.errors import ScenarioError
    from scenarios.spec import load_library, load_scenario

    out: list[Scenario] = []
    for item in _names(where, "scenarios", value):
        try:
            if item.startswith("tag:"):
                found = load_library(item[4:])
                if not found:
                    raise ScenarioError(f"no library scenario carries the tag {item[4:]!r}")
                out += found
            else:
                local = base / item if base is not None else None
                out.append(load_scenario(local if local is not None and local.is_file() else item))
        except ScenarioError as exc:
            raise StudyError(f"{where}: 'scenarios': {item!r}: {exc}") from None
    names = [sc.name for sc in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise StudyError(f"{where}: 'scenarios': {twice} selected twice (a name and a tag?)")
    return tuple(out)


def _predictors(where: str, value: Any) -> tuple[str, ...]:
    from scenarios.predictors import PREDICTOR_NAMES

    names = _names(where, "predictors", value)
    bad = [p for p in names if p not in PREDICTOR_NAMES]
    if bad:
        raise StudyError(f"{where}: 'predictors': unknown {bad}; choose from {list(PREDICTOR_NAMES)}")
    if len(set(names)) != len(names):
        raise StudyError(f"{where}: 'predictors': a predictor is listed twice ({names})")
    return tuple(names)


def _planner_grid(where: str, value: Any) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    if not isinstance(value, Mapping):
        raise StudyError(f"{where}: must be a table of MPCConfig options, got {describe(value)}")
    grid = []
    for key in sorted(value):
        values = value[key] if isinstance(value[key], list) else [value[key]]
        if not values or not all(isinstance(v, (str, int, float, bool)) for v in values):
            raise StudyError(
                f"{where}: '{key}' must be a value or a non-empty list of values "
                f"(string, number, boolean), got {describe(value[key])}"
            )
        if len({json.dumps(v) for v in values}) != len(values):
            raise StudyError(f"{where}: '{key}' lists a value twice: {values}")
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            raise StudyError(f"{where}: '{key}' must be finite, got {values}")
        grid.append((str(key), tuple(values)))
    return tuple(grid)


def _check_option_sets(where: str, study: Study) -> None:
    from scenarios.sweep import check_planner_options

    for opts in study.option_sets:
        try:
            check_planner_options(dict(opts))
        except (PedmpcError, ValueError, TypeError) as exc:
            raise StudyError(f"{where}: option set {dict(opts)}: {exc}") from None


def parse_shards(text: str | None, study: Study, *, option: str = "--shards") -> tuple[int, int]:
    """``(first, stop)`` shards of ``"A:B"`` (shards A .. B - 1), ``"A"`` (one shard), ``"A:"``
    or ``":B"``; None: every shard.

    Raises
    ------
    StudyError
        Not of that form, empty, or beyond the study's shards (the count is named).
    """
    n = study.n_shards
    if text is None:
        return 0, n
    parts = text.split(":")
    try:
        if len(parts) == 1:
            first = int(parts[0])
            stop = first + 1
        elif len(parts) == 2:
            first = int(parts[0]) if parts[0].strip() else 0
            stop = int(parts[1]) if parts[1].strip() else n
        else:
            raise ValueError
    except ValueError:
        raise StudyError(f"{option} {text!r}: expected A:B (shards A to B - 1), A, A: or :B") from None
    if not 0 <= first < stop <= n:
        raise StudyError(
            f"{option} {text}: the study has {n} shard(s) of {study.shard_size} "
            f"tasks (0..{n - 1}); give A:B with 0 <= A < B <= {n}"
        )
    return first, stop


def study_manifest(command: str, study: Study, *, backend: str = "local") -> dict[str, Any]:
    """The sweep manifest of a study about to start (:func:`scenarios.sweep_store.new_manifest`
    with ``seeds`` as ``{"start", "count"}``, ``planner_options`` as the grid and a ``study``
    entry: name, file, shard size and count)."""
    out = new_manifest(
        command, study.scenarios, study.predictors, [], None, n_tasks=study.n_tasks, backend=backend
    )
    out.update(study.to_manifest())
    out["study"] = {
        "name": study.name,
        "file": study.source,
        "shard_size": study.shard_size,
        "shards": study.n_shards,
    }
    return out


# ---------------------------------------------------------------------------- running
@dataclass
class StudyCounts:
    """Tasks of a study by state in a store (:func:`study_counts`)."""

    ok: int = 0
    errors: int = 0
    total: int = 0

    @property
    def missing(self) -> int:
        """Tasks without a row."""
        return self.total - self.ok - self.errors


def study_counts(study: Study, store: EpisodeStore) -> StudyCounts:
    """How many of the study's tasks ``store`` holds as ok and as failed (last row counts)."""
    state = bytearray(study.n_tasks)  # 0 missing, 1 ok, 2 error
    for row in store.iter_rows():
        i = study.index_of(row["key"])
        if i is not None:
            state[i] = 1 if row.get("status") == "ok" else 2
    return StudyCounts(state.count(1), state.count(2), study.n_tasks)


def stream_study(
    study: Study,
    store: EpisodeStore,
    executor: Any,
    *,
    shards: tuple[int, int] | None = None,
    progress: bool = True,
    done: bytearray | None = None,
) -> int:
    """Run the tasks of ``shards`` (default all) that ``store`` has not finished.

    Each row is appended to ``store`` as it arrives (once per task: a repeated row of a
    task is ignored); the driver keeps one byte per task, not the rows.

    Parameters
    ----------
    study : Study
    store : EpisodeStore
        The sweep's ``episodes.jsonl`` (finished tasks are skipped, failed ones run again).
    executor : Executor
        From :func:`scenarios.backends.make_executor`.
    shards : (int, int), optional
        Shards ``first .. stop - 1`` (:func:`parse_shards`).
    progress : bool
        Show the progress bar (over the tasks of ``shards``).
    done : bytearray, optional
        :meth:`Study.done_flags` of ``store`` when already read (updated as rows arrive).

    Returns
    -------
    int
        Rows recorded by this run.

    Raises
    ------
    KeyboardInterrupt
        Ctrl-C (the rows recorded so far are in ``store``).
    """
    from scenarios.sweep import execute

    first, stop = shards if shards is not None else (0, study.n_shards)
    span = study.shard_range(first, stop)
    seen = study.done_flags(store) if done is None else done
    initial = sum(seen[i] for i in span)
    pending = (t for i, t in zip(span, study.tasks(span.start, span.stop), strict=True) if not seen[i])
    recorded = 0

    def record(row: dict[str, Any]) -> None:
        nonlocal recorded
        i = study.index_of(row["key"])
        if i is None or seen[i]:
            return
        seen[i] = 1
        store.append(row)
        recorded += 1

    first_task = next(pending, None)
    with store:
        if first_task is not None:  # nothing to run: no pool, no Ray started
            execute(
                executor,
                itertools.chain([first_task], pending),
                record,
                total=len(span),
                initial=initial,
                progress=progress,
            )
    return recorded


class StoredRows:
    """The stored row of each task of a study, read back one at a time by byte offset.

    One pass over ``store`` records where the last line of each task starts (8 bytes per
    task, as :meth:`EpisodeStore.rows`: a later line of a key replaces an earlier one); each
    call then reads the rows of the given indices in that order, so writing every episode
    (``episodes.csv``, ``sweep.json``) never holds them all.
    """

    def __init__(self, study: Study, store: EpisodeStore) -> None:
        self.path = store.path
        self.offsets = np.full(study.n_tasks, -1, np.int64)
        if not self.path.is_file():
            return
        with self.path.open("rb") as fh:
            pos = 0
            for line in fh:
                row = _parse(line)
                i = None if row is None else study.index_of(row["key"])
                if i is not None:
                    self.offsets[i] = pos
                pos += len(line)

    def __call__(self, indices: Iterable[int]) -> Iterator[dict[str, Any]]:
        """The rows of the tasks ``indices`` that have one, in that order."""
        if not self.path.is_file():
            return
        with self.path.open("rb") as fh:
            for i in indices:
                if self.offsets[i] >= 0:
                    fh.seek(int(self.offsets[i]))
                    row = _parse(fh.readline())
                    if row is not None:
                        yield row


def _parse(line: bytes) -> dict[str, Any] | None:
    """A stored line's row (None: not a JSON object with a ``key``, e.g. half-written)."""
    try:
        row = json.loads(line)
    except ValueError:
        return None
    return row if isinstance(row, dict) and isinstance(row.get("key"), str) else None


# ---------------------------------------------------------------------------- summary
_FIELDS = (
    ("collision", bool),
    ("min_clearance", float),
    ("goal_reached", bool),
    ("time_to_goal", float),
    ("n_steps", int),
    ("fallback_count", int),
    ("solve_ms_median", float),
    ("solve_ms_p95", float),
    ("max_decel", float),
    ("real_time_factor", float),
    ("yield_time", float),
    ("occupancy_time", float),
)
"""The row fields :func:`scenarios.sweep.summarize` reads (and their types)."""
_TIME_TO_GOAL = [name for name, _ in _FIELDS].index("time_to_goal")


@dataclass
class _Columns:
    """The summary fields of every task, in task order (fixed size: 12 floats per task)."""

    status: np.ndarray  # (n,) int8: 0 missing, 1 ok, 2 error
    values: np.ndarray  # (n, len(_FIELDS)) float
    present: np.ndarray  # (n, len(_FIELDS)) bool

    @staticmethod
    def read(study: Study, store: EpisodeStore) -> _Columns:
        n, f = study.n_tasks, len(_FIELDS)
        cols = _Columns(np.zeros(n, np.int8), np.full((n, f), np.nan), np.zeros((n, f), bool))
        for row in store.iter_rows():
            i = study.index_of(row["key"])
            if i is None:
                continue
            ok = row.get("status") == "ok"
            cols.status[i] = 1 if ok else 2
            cols.present[i] = False
            for j, (name, _) in enumerate(_FIELDS):
                if ok and isinstance(row.get(name), (int, float)):
                    cols.values[i, j], cols.present[i, j] = float(row[name]), True
        return cols

    def references(self, study: Study, base: int) -> dict[str, float]:
        """Time to goal [s] of the ok reference runs of the option set starting at ``base``."""
        first = base + study.tasks_per_option_set - len(study.scenarios)
        return {
            sc.name: float(self.values[first + s, _TIME_TO_GOAL])
            for s, sc in enumerate(study.scenarios)
            if self.status[first + s] == 1 and self.present[first + s, _TIME_TO_GOAL]
        }

    def group(
        self,
        study: Study,
        base: int,
        scenarios: Sequence[int],
        p: int,
        empty: Mapping[str, float],
        label: str,
    ) -> dict[str, Any] | None:
        """:func:`scenarios.sweep.summarize`'s summary of predictor ``p`` over ``scenarios``
        (indices) of the option set at ``base``, as scenario ``label``, from the columns (the
        same numbers; None when no task of the group has a row)."""
        from scenarios.sweep import _METRICS

        idx = np.concatenate(
            [
                np.arange(first, first + study.seed_count)
                for first in (base + (s * len(study.predictors) + p) * study.seed_count for s in scenarios)
            ]
        )
        scen = np.repeat(np.asarray(scenarios), study.seed_count)
        done = self.status[idx] != 0
        idx, scen = idx[done], scen[done]
        if not len(idx):
            return None
        ok = self.status[idx] == 1
        refs = np.array([empty.get(sc.name, math.nan) for sc in study.scenarios])
        metrics = (
            _aggregate_columns(self.values[idx[ok]].T.copy(), self.present[idx[ok]].T, refs[scen[ok]])
            if ok.any()
            else dict.fromkeys(_METRICS, math.nan)
        )
        return {
            "predictor": study.predictors[p],
            "scenario": label,
            "episodes": int(ok.sum()),
            "errors": int((~ok).sum()),
            **metrics,
        }


def _aggregate_columns(v: np.ndarray, has: np.ndarray, emp: np.ndarray) -> dict[str, Any]:
    """``scenarios.sweep._aggregate`` over columns: ``v[j]`` the values of field ``j`` of
    :data:`_FIELDS` (one contiguous row per field, tasks in task order), ``has`` whether each
    was present, ``emp`` each task's reference time to goal [s] (NaN: none). The same
    operations on the same values in the same order: the same numbers."""
    c = {name: v[j] for j, (name, _) in enumerate(_FIELDS)}
    h = {name: has[j] for j, (name, _) in enumerate(_FIELDS)}
    clear = np.where(np.isfinite(c["min_clearance"]), c["min_clearance"], np.nan)
    seen = bool(np.isfinite(clear).any())
    reached, tg = c["goal_reached"].astype(bool), c["time_to_goal"]
    ratios = reached & (emp > 0)
    steps, fallbacks = int(c["n_steps"].sum()), int(c["fallback_count"].sum())

    def bound_ratio(key: str) -> float:
        use = h[key] & np.isfinite(c[key]) & (emp > 0)
        return float(np.mean(c[key][use] / emp[use])) if use.any() else math.nan

    yt = c["yield_time"]
    over = reached & h["yield_time"] & np.isfinite(yt) & (yt > 0)
    return {
        "collision_rate": float(np.mean(c["collision"].astype(bool))),
        "clearance_min": float(np.nanmin(clear)) if seen else math.nan,
        "clearance_p5": float(np.nanpercentile(clear, 5)) if seen else math.nan,
        "clearance_p50": float(np.nanpercentile(clear, 50)) if seen else math.nan,
        "time_to_goal_mean": float(np.mean(tg[reached])) if reached.any() else math.nan,
        "time_ratio_empty": float(np.mean(tg[ratios] / emp[ratios])) if ratios.any() else math.nan,
        "yield_ratio_empty": bound_ratio("yield_time"),
        "occupancy_ratio_empty": bound_ratio("occupancy_time"),
        "time_ratio_yield": float(np.mean(tg[over] / yt[over])) if over.any() else math.nan,
        "yield_infeasible": int((h["yield_time"] & ~np.isfinite(yt)).sum()),
        "goal_rate": int(reached.sum()) / len(tg),
        "fallback_rate": fallbacks / max(1, steps),
        "episodes_with_fallback": float(np.mean(c["fallback_count"] > 0)),
        "solve_ms_median": float(np.median(c["solve_ms_median"])),
        "solve_ms_p95": float(np.median(c["solve_ms_p95"])),
        "max_decel_mean": float(np.mean(c["max_decel"])),
        "real_time_factor_median": float(np.median(c["real_time_factor"])),
    }


def summarize_study(study: Study, store: EpisodeStore) -> dict[str, Any]:
    """The study's summary from ``store``, per planner option set, in task order.

    Returns
    -------
    dict
        ``summary`` and ``per_scenario`` (lists of :func:`scenarios.sweep.summarize` dicts,
        each with its ``planner_options``), ``empty_time_to_goal`` (per option set: scenario
        -> time to goal [s] of the reference run), ``counts`` (:class:`StudyCounts` as a dict).
        Missing tasks are left out (a partial study summarizes what is done).
    """
    cols = _Columns.read(study, store)
    summary: list[dict[str, Any]] = []
    per: list[dict[str, Any]] = []
    empty_all = []
    n_sc, n_pred = len(study.scenarios), len(study.predictors)
    by_name = sorted(range(n_sc), key=lambda s: study.scenarios[s].name)
    groups = [(summary, list(range(n_sc)), "all")] + [(per, [s], study.scenarios[s].name) for s in by_name]
    for o, opts in enumerate(study.option_sets):
        base = o * study.tasks_per_option_set
        empty = cols.references(study, base)
        empty_all.append({"planner_options": dict(opts), "empty": empty})
        for out, scenarios, label in groups:
            for p in range(n_pred):
                d = cols.group(study, base, scenarios, p, empty, label)
                if d is not None:
                    out.append({"planner_options": dict(opts), **d})
    counts = {
        "ok": int((cols.status == 1).sum()),
        "errors": int((cols.status == 2).sum()),
        "total": study.n_tasks,
    }
    return {"summary": summary, "per_scenario": per, "empty_time_to_goal": empty_all, "counts": counts}
