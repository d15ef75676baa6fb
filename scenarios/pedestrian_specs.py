"""How a pedestrian moves: one frozen spec type per kind, and the scenario file's table of them.

Three kinds share the base :class:`PedestrianSpec` (body ``radius``, ``behaviour`` label):

- :class:`WalkerSpec`: a stochastic walker, or a group of them, on a polyline (walk-graph
  ``route`` or explicit ``waypoints``), see :mod:`scenarios.pedestrians`;
- :class:`TrackReplaySpec`: a given track (``track_t``, ``track_xy``) played back;
- :class:`DatasetReplaySpec`: a real recorded road crossing from a ``dataset``, placed on a
  zebra by :func:`scenarios.replays.place_track`.

Every field declares its default and its checker (:mod:`scenarios.errors`) once, in its
dataclass (:func:`checked`); the checks run on construction, so a spec built in Python is held
to the scenario file's rules. A ``[[pedestrians]]`` table of a scenario file may hold the keys
of every kind (:data:`PEDESTRIAN_KEYS`): :func:`pedestrian_spec` takes the kind from its source
key (``route``/``waypoints``, ``track_t``, ``dataset``) and rejects a key of another kind set to
anything but its default (a key that would be ignored is an error).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import Field, dataclass, field, fields
from types import SimpleNamespace
from typing import Any, ClassVar, TypeVar

import numpy as np

from scenarios.errors import (
    Checker,
    Choice,
    Flag,
    Integer,
    Interval,
    Number,
    NumberList,
    PointList,
    ScenarioError,
    Text,
    TextList,
    check_fields,
    field_error,
)
from scenarios.replays import CROSSWALKS, DATASETS

BEHAVIOURS = ("nominal", "stop_on_crosswalk", "turn_back", "jaywalk", "late_start", "replay")
WALK_SPEED_RANGE = (0.4, 2.5)
"""Walking speeds [m/s] a walker's speed is drawn in (``speed`` must lie in it)."""
WORLD_BOUND = 1000.0
"""Largest coordinate magnitude [m] of a waypoint or replayed position."""
PATH_BOUND = 1000.0
"""Largest distance along a polyline [m] (``start_s``, ``stop_at``, ``turn_back_at``); each is
also checked against its own polyline (:func:`scenarios.pedestrians.check_path_positions`)."""
MAX_GROUP = 16
"""Largest ``count`` of a group."""

_T = TypeVar("_T")


def checked(default: _T, check: Checker, *, shown: bool = True) -> _T:
    """A dataclass field with ``default`` whose value ``check`` validates and normalises
    (``shown``: in the repr)."""
    out: Any = field(default=default, repr=shown, metadata={"check": check})
    return out


_CHECKS: dict[type, dict[str, Checker]] = {}


def field_checks(cls: type) -> dict[str, Checker]:
    """The checker of every field of a spec class, in field order (base fields first)."""
    if cls not in _CHECKS:
        _CHECKS[cls] = {f.name: f.metadata["check"] for f in fields(cls)}
    return _CHECKS[cls]


def own_fields(cls: type) -> tuple[Field[Any], ...]:
    """The fields a spec kind adds to :class:`PedestrianSpec`, in declaration order."""
    base = {f.name for f in fields(PedestrianSpec)}
    return tuple(f for f in fields(cls) if f.name not in base)


# --------------------------------------------------------------------------- the kinds
@dataclass(frozen=True, kw_only=True)
class PedestrianSpec:
    """What every kind of pedestrian has (the base of the spec kinds, not built itself).

    Attributes
    ----------
    radius : float
        Body radius used for collisions and clearance [m].
    behaviour : str
        Label for tables and plots, one of :data:`BEHAVIOURS` (a replay's tracks are labelled
        ``"replay"`` whatever it says).
    """

    kind: ClassVar[str] = ""
    radius: float = checked(0.3, Number(0.0, 1.0, lo_open=True, unit="m"))
    behaviour: str = checked("nominal", Choice(*BEHAVIOURS))

    def __post_init__(self) -> None:
        if not type(self).kind:
            raise ScenarioError(
                "PedestrianSpec is the base of WalkerSpec, TrackReplaySpec and "
                "DatasetReplaySpec: build one of those, or pedestrian_spec(**table)"
            )
        check_fields(self, "pedestrian", field_checks(type(self)))
        self._check()

    def _check(self) -> None:
        """The kind's rules across fields (after every field's own check)."""

    @property
    def dataset(self) -> str:
        """The dataset whose recording is replayed (``""``: none, only a
        :class:`DatasetReplaySpec` replays one)."""
        return ""

    def table(self) -> dict[str, Any]:
        """The spec as a complete ``[[pedestrians]]`` table: every key of
        :data:`PEDESTRIAN_KEYS`, those of the other kinds at their defaults
        (``pedestrian_spec(**spec.table()) == spec``)."""
        return {**_DEFAULTS, **{f.name: getattr(self, f.name) for f in fields(self)}}


@dataclass(frozen=True, kw_only=True)
class WalkerSpec(PedestrianSpec):
    """A walker (or a group of ``count`` walkers) on a polyline, see :mod:`scenarios.pedestrians`.

    Distances along the path are checked against the path by
    :func:`scenarios.pedestrians.check_path_positions` (at load time and at spawn time).

    Attributes
    ----------
    route : tuple of str
        Walk-graph node names visited in order (consecutive nodes joined by straight lines).
    waypoints : tuple of (float, float)
        Explicit polyline [m] instead of ``route`` (e.g. a jaywalker crossing mid-block).
    start_s, start_s_std : float
        Initial distance along the polyline [m] (before its end) and its random spread (std)
        [m].
    speed, speed_std : float
        Mean walking speed [m/s], in :data:`WALK_SPEED_RANGE`, and the std of the per-person
        speed [m/s] (normal truncated at two standard deviations, clipped to
        :data:`WALK_SPEED_RANGE`).
    speed_noise : float
        Std of the Ornstein-Uhlenbeck speed fluctuation [m/s] (time constant 2 s).
    lateral_std : float
        Std of the Ornstein-Uhlenbeck lateral wander about the polyline [m] (time constant 3 s).
    delay, delay_std : float
        Time standing still at the start before walking [s] (a late starter) and its spread
        (std of a normal draw, clipped at 0).
    delay_max : float or None
        If set, the delay is drawn uniformly from ``[delay, delay_max]`` instead (arrivals
        timed independently of the ego; ``delay_std`` must then be 0). Each member of a group
        draws its own delay.
    pause_rate : float
        Rate of random pauses [1/s].
    pause_duration : (float, float)
        Range of a random pause's duration [s].
    stop_at : float or None
        Distance along the polyline [m] where the pedestrian stops (e.g. on the crosswalk).
    stop_duration : float
        Duration of that stop [s].
    turn_back_at : float or None
        Distance along the polyline [m] where the pedestrian turns round and walks back to the
        start.
    count : int
        Members of the group (1: a single pedestrian).
    spacing : float
        Distance between group members along the polyline [m].
    lateral_spacing : float
        Lateral distance between group members [m].
    """

    kind: ClassVar[str] = "walker"
    route: tuple[str, ...] = checked((), TextList())
    waypoints: tuple[tuple[float, float], ...] = checked((), PointList(WORLD_BOUND))
    start_s: float = checked(0.0, Number(0.0, PATH_BOUND, unit="m"))
    start_s_std: float = checked(0.0, Number(0.0, 100.0, unit="m"))
    speed: float = checked(1.3, Number(*WALK_SPEED_RANGE, unit="m/s"))
    speed_std: float = checked(0.1, Number(0.0, 1.0, unit="m/s"))
    speed_noise: float = checked(0.05, Number(0.0, 1.0, unit="m/s"))
    lateral_std: float = checked(0.1, Number(0.0, 2.0, unit="m"))
    delay: float = checked(0.0, Number(0.0, 120.0, unit="s"))
    delay_std: float = checked(0.0, Number(0.0, 60.0, unit="s"))
    delay_max: float | None = checked(None, Number(0.0, 120.0, unit="s", optional=True))
    pause_rate: float = checked(0.0, Number(0.0, 10.0, unit="1/s"))
    pause_duration: tuple[float, float] = checked((0.5, 2.0), Interval(0.0, 120.0, unit="s"))
    stop_at: float | None = checked(None, Number(0.0, PATH_BOUND, unit="m", optional=True))
    stop_duration: float = checked(0.0, Number(0.0, 120.0, unit="s"))
    turn_back_at: float | None = checked(None, Number(0.0, PATH_BOUND, lo_open=True, unit="m", optional=True))
    count: int = checked(1, Integer(1, MAX_GROUP))
    spacing: float = checked(1.0, Number(0.0, 10.0, unit="m"))
    lateral_spacing: float = checked(0.6, Number(0.0, 5.0, unit="m"))

    def _check(self) -> None:
        n_sources = int(bool(self.route)) + int(bool(self.waypoints))
        if n_sources != 1:
            raise ScenarioError(
                "a walker needs exactly one of 'route' (node names) or "
                f"'waypoints' ([x, y] list), got {n_sources}"
            )
        if self.route and len(self.route) < 2:
            raise ScenarioError(f"a route needs at least 2 nodes, got {list(self.route)}")
        if self.waypoints and (
            len(self.waypoints) < 2
            or any(a == b for a, b in zip(self.waypoints[:-1], self.waypoints[1:], strict=True))
        ):
            raise ScenarioError(
                "waypoints need at least 2 points [[x, y], ...], consecutive "
                f"points distinct, got {list(self.waypoints)}"
            )
        if self.delay_max is not None:
            if self.delay_max < self.delay:
                raise ScenarioError(
                    f"pedestrian delay_max must be >= delay ({self.delay} s), got {self.delay_max!r}"
                )
            if self.delay_std > 0:
                raise ScenarioError(
                    "pedestrian delay_max (uniform delay) and delay_std (normal "
                    "delay) exclude each other: set one"
                )

    @property
    def latest_start(self) -> tuple[str, float]:
        """The key and value [s] of the latest time the walker may start (``delay``, or
        ``delay_max`` for a uniform delay)."""
        return ("delay", self.delay) if self.delay_max is None else ("delay_max", self.delay_max)


@dataclass(frozen=True, kw_only=True)
class TrackReplaySpec(PedestrianSpec):
    """A given track played back (one person, linear interpolation onto the simulation grid).

    Attributes
    ----------
    track_t : tuple of float
        Sample times [s], at least two, strictly increasing.
    track_xy : tuple of (float, float)
        Positions [m] at ``track_t``.
    """

    kind: ClassVar[str] = "track"
    track_t: tuple[float, ...] = checked((), NumberList(1e4, "s"))
    track_xy: tuple[tuple[float, float], ...] = checked((), PointList(WORLD_BOUND), shown=False)

    def _check(self) -> None:
        _check_track_lengths(self.track_t, self.track_xy)
        if len(self.track_t) < 2 or np.any(np.diff(self.track_t) <= 0):
            raise ScenarioError("replay track_t needs >= 2 strictly increasing times [s]")


@dataclass(frozen=True, kw_only=True)
class DatasetReplaySpec(PedestrianSpec):
    """A real recorded road crossing replayed on a zebra (:mod:`scenarios.replays`).

    Attributes
    ----------
    dataset : str
        The dataset the recording comes from, one of :data:`scenarios.replays.DATASETS`.
    crosswalk : str
        The zebra crossed (``"S"``, ``"N"``, ``"E"`` or ``"W"``).
    cross_time, cross_time_std : float
        Episode time at which the pedestrian reaches the road's centre line [s], and its random
        spread (std, truncated at two standard deviations) [s].
    track_index : int or None
        Which candidate track (:func:`scenarios.replays.replay_candidates`); None: the episode
        seed's (``(seed + i) % n_candidates`` for the scenario's ``i``-th dataset replay, so
        seeds ``0 .. n - 1`` replay every track once and two replays of one episode differ), or
        a random one when no seed is given.
    flip : bool
        Mirror the recorded walking direction.
    """

    kind: ClassVar[str] = "dataset"
    dataset: str = checked("", Text())  # a field over the base's property
    crosswalk: str = checked("S", Choice(*CROSSWALKS))
    cross_time: float = checked(5.0, Number(-120.0, 240.0, unit="s"))
    cross_time_std: float = checked(0.0, Number(0.0, 60.0, unit="s"))
    track_index: int | None = checked(None, Integer(0, 10**6, optional=True))
    flip: bool = checked(False, Flag())

    def _check(self) -> None:
        _check_dataset(self.dataset)


KINDS: tuple[type[PedestrianSpec], ...] = (WalkerSpec, TrackReplaySpec, DatasetReplaySpec)
"""The spec kinds, in the order of a scenario table's keys."""


def _check_dataset(dataset: str) -> None:
    if dataset not in DATASETS:
        raise field_error("pedestrian", "dataset", f"one of {list(DATASETS)}", dataset)


def _check_track_lengths(track_t: tuple[float, ...], track_xy: tuple[Any, ...]) -> None:
    if len(track_t) != len(track_xy):
        raise ScenarioError(
            f"replay track_t has {len(track_t)} samples but track_xy has {len(track_xy)}: they must match"
        )


# --------------------------------------------------------------------------- the table
def _table_checks() -> dict[str, Checker]:
    """Every key of a ``[[pedestrians]]`` table with its checker: the walker's keys, the common
    ones, then the track and dataset replays' keys (the order errors are reported in)."""
    walker = {f.name: f.metadata["check"] for f in own_fields(WalkerSpec)}
    common = field_checks(PedestrianSpec)
    replays = {f.name: f.metadata["check"] for kind in KINDS[1:] for f in own_fields(kind)}
    return {**walker, **common, **replays}


_TABLE_CHECKS = _table_checks()
PEDESTRIAN_KEYS = frozenset(_TABLE_CHECKS)
"""The keys a ``[[pedestrians]]`` table may hold (the fields of every kind)."""
_DEFAULTS = {f.name: f.default for kind in KINDS for f in fields(kind)}
_SOURCES = {
    "route": WalkerSpec,
    "waypoints": WalkerSpec,
    "track_t": TrackReplaySpec,
    "dataset": DatasetReplaySpec,
}
"""The key that makes a table a walker, a track replay or a dataset replay."""


def pedestrian_spec(**table: Any) -> PedestrianSpec:
    """The spec one ``[[pedestrians]]`` table describes, of the kind its source key names.

    Parameters
    ----------
    **table
        Keys of :data:`PEDESTRIAN_KEYS`: exactly one source (``route`` or ``waypoints`` for a
        :class:`WalkerSpec`, ``track_t`` with ``track_xy`` for a :class:`TrackReplaySpec`,
        ``dataset`` for a :class:`DatasetReplaySpec`), then keys of that kind or of every kind
        (``radius``, ``behaviour``). A key of another kind is accepted only at its default.

    Raises
    ------
    ScenarioFieldError
        A value of the wrong type or out of range (the first in table order), or an unknown
        dataset.
    ScenarioError
        An unknown key, not exactly one source, replay tracks of different lengths, a key of
        another kind, or the kind's own rules (:class:`WalkerSpec`, :class:`TrackReplaySpec`).
    """
    unknown = set(table) - PEDESTRIAN_KEYS
    if unknown:
        raise ScenarioError(f"unknown pedestrian keys {sorted(unknown)}; allowed: {sorted(PEDESTRIAN_KEYS)}")
    values = _normalised(table)
    kind = _kind(values)
    _check_foreign_keys(kind, values)
    own = {f.name for f in fields(kind)}
    return kind(**{k: v for k, v in values.items() if k in own})


def _normalised(table: Mapping[str, Any]) -> dict[str, Any]:
    """Every key's value (its default where absent) checked and normalised, in table order."""
    values = SimpleNamespace(**{key: table.get(key, _DEFAULTS[key]) for key in _TABLE_CHECKS})
    check_fields(values, "pedestrian", _TABLE_CHECKS)
    return vars(values)


def _kind(values: Mapping[str, Any]) -> type[PedestrianSpec]:
    """The kind of a table: exactly one source key, a known dataset, matching track lengths."""
    sources = [key for key in _SOURCES if values[key]]
    if len(sources) != 1:
        raise ScenarioError(
            "a pedestrian needs exactly one of 'route' (node names), 'waypoints' ([x, y] "
            f"list), 'track_t' + 'track_xy' (replay) or 'dataset' (replay of a recorded "
            f"crossing), got {len(sources)}"
        )
    if values["dataset"]:
        _check_dataset(values["dataset"])
    _check_track_lengths(values["track_t"], values["track_xy"])
    return _SOURCES[sources[0]]


def _set_keys(kind: type[PedestrianSpec], values: Mapping[str, Any], skip: tuple[str, ...]) -> list[str]:
    """The keys of ``kind`` (but ``skip``) whose values differ from their defaults."""
    return [f.name for f in own_fields(kind) if f.name not in skip and values[f.name] != f.default]


def _check_foreign_keys(kind: type[PedestrianSpec], values: Mapping[str, Any]) -> None:
    """No key of one kind is set on a table of another: it would be ignored."""
    replay_only = _set_keys(DatasetReplaySpec, values, skip=("dataset",))
    if replay_only and kind is not DatasetReplaySpec:
        raise ScenarioError(f"pedestrian keys {replay_only} only apply to a dataset replay (set 'dataset')")
    if kind is WalkerSpec:
        return
    if values["count"] != 1:
        raise ScenarioError(f"a replayed pedestrian is one person: count must be 1, got {values['count']!r}")
    walker_only = _set_keys(WalkerSpec, values, skip=("route", "waypoints", "count"))
    if walker_only:
        raise ScenarioError(
            f"pedestrian keys {walker_only} apply to walkers (route or waypoints), not "
            "to replays (use cross_time for those)"
        )
