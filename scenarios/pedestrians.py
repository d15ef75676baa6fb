"""Simulated pedestrians: stochastic walkers on the walk graph and replays of given tracks.

Pedestrians do not react to the ego car (the worst case for the planner, and what makes an
oracle predictor possible): a whole episode's pedestrian motion is therefore generated up front
by the pure function :func:`spawn_pedestrians` from the specs and an explicit
``numpy.random.Generator``, as :class:`PedestrianTracks` on the simulation time grid. The
environment moves its pedestrian objects along these tracks and checks collisions.

A walker follows a polyline (walk-graph nodes or explicit waypoints) at its own speed, with
Ornstein-Uhlenbeck fluctuations of speed and lateral offset, random pauses, and optional
off-nominal behaviour: a stop on the crosswalk (``stop_at``/``stop_duration``), turning back
(``turn_back_at``), crossing outside the zebra (explicit ``waypoints``), a late start
(``delay``). Groups are several members sharing a route and a speed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from prediction.graph import WalkGraph
from scenarios.errors import (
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
also checked against its own polyline (:func:`check_path_positions`)."""
MAX_GROUP = 16
"""Largest ``count`` of a group."""


@dataclass(frozen=True)
class PedestrianSpec:
    """How one pedestrian (or a group) walks.

    Every field's type, finiteness and range are checked on construction
    (``_PEDESTRIAN_FIELDS``), and so are the keys that only apply to walkers or to dataset
    replays; distances along the path are checked against the path by
    :func:`check_path_positions` (at load time and at spawn time).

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
        timed independently of the ego; ``delay_std`` must then be 0). Walkers only; each
        member of a group draws its own delay.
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
    radius : float
        Body radius used for collisions and clearance [m].
    behaviour : str
        Label for tables and plots, one of :data:`BEHAVIOURS`.
    track_t : tuple of float
        Replay: sample times [s] of a given track (then ``track_xy`` is required).
    track_xy : tuple of (float, float)
        Replay: positions [m] at ``track_t``.
    dataset : str
        Replay of a real recorded road crossing from this dataset (one of
        :data:`scenarios.replays.DATASETS`), placed on ``crosswalk`` by
        :func:`scenarios.replays.place_track`.
    crosswalk : str
        Dataset replay: the zebra crossed (``"S"``, ``"N"``, ``"E"`` or ``"W"``).
    cross_time, cross_time_std : float
        Dataset replay: episode time at which the pedestrian reaches the road's centre line [s],
        and its random spread (std, truncated at two standard deviations) [s].
    track_index : int or None
        Dataset replay: which candidate track (:func:`scenarios.replays.replay_candidates`);
        None: the episode seed's (``(seed + i) % n_candidates`` for the scenario's ``i``-th
        dataset replay, so seeds ``0 .. n - 1`` replay every track once and two replays of one
        episode differ), or a random one when no seed is given.
    flip : bool
        Dataset replay: mirror the recorded walking direction.
    """

    route: tuple[str, ...] = ()
    waypoints: tuple[tuple[float, float], ...] = ()
    start_s: float = 0.0
    start_s_std: float = 0.0
    speed: float = 1.3
    speed_std: float = 0.1
    speed_noise: float = 0.05
    lateral_std: float = 0.1
    delay: float = 0.0
    delay_std: float = 0.0
    delay_max: float | None = None
    pause_rate: float = 0.0
    pause_duration: tuple[float, float] = (0.5, 2.0)
    stop_at: float | None = None
    stop_duration: float = 0.0
    turn_back_at: float | None = None
    count: int = 1
    spacing: float = 1.0
    lateral_spacing: float = 0.6
    radius: float = 0.3
    behaviour: str = "nominal"
    track_t: tuple[float, ...] = ()
    track_xy: tuple[tuple[float, float], ...] = field(default=(), repr=False)
    dataset: str = ""
    crosswalk: str = "S"
    cross_time: float = 5.0
    cross_time_std: float = 0.0
    track_index: int | None = None
    flip: bool = False

    def __post_init__(self) -> None:
        check_fields(self, "pedestrian", _PEDESTRIAN_FIELDS)
        self._check_source()
        self._check_kind_keys()
        if self.route and len(self.route) < 2:
            raise ScenarioError(f"a route needs at least 2 nodes, got {list(self.route)}")
        if self.waypoints and (len(self.waypoints) < 2 or any(
                a == b for a, b in zip(self.waypoints[:-1], self.waypoints[1:], strict=True))):
            raise ScenarioError("waypoints need at least 2 points [[x, y], ...], consecutive "
                                f"points distinct, got {list(self.waypoints)}")
        if self.track_t and (len(self.track_t) < 2 or np.any(np.diff(self.track_t) <= 0)):
            raise ScenarioError("replay track_t needs >= 2 strictly increasing times [s]")
        if self.delay_max is not None:
            if self.delay_max < self.delay:
                raise ScenarioError(
                    f"pedestrian delay_max must be >= delay ({self.delay} s), got "
                    f"{self.delay_max!r}"
                )
            if self.delay_std > 0:
                raise ScenarioError("pedestrian delay_max (uniform delay) and delay_std (normal "
                                    "delay) exclude each other: set one")

    def _check_source(self) -> None:
        """Exactly one source of motion, and a known dataset."""
        n_sources = sum([bool(self.route), bool(self.waypoints), bool(self.track_t),
                         bool(self.dataset)])
        if n_sources != 1:
            raise ScenarioError(
                "a pedestrian needs exactly one of 'route' (node names), 'waypoints' ([x, y] "
                f"list), 'track_t' + 'track_xy' (replay) or 'dataset' (replay of a recorded "
                f"crossing), got {n_sources}"
            )
        if self.dataset and self.dataset not in DATASETS:
            raise field_error("pedestrian", "dataset", f"one of {list(DATASETS)}", self.dataset)
        if len(self.track_t) != len(self.track_xy):
            raise ScenarioError(
                f"replay track_t has {len(self.track_t)} samples but track_xy has "
                f"{len(self.track_xy)}: they must match"
            )

    def _check_kind_keys(self) -> None:
        """Keys of one kind of pedestrian (walker, dataset replay) are not set on another:
        a key that would be ignored is an error."""
        defaults = _PEDESTRIAN_DEFAULTS
        replay_only = [k for k in _DATASET_KEYS if getattr(self, k) != defaults[k]]
        if replay_only and not self.dataset:
            raise ScenarioError(f"pedestrian keys {replay_only} only apply to a dataset replay "
                                "(set 'dataset')")
        if self.track_t or self.dataset:
            if self.count != 1:
                raise ScenarioError(f"a replayed pedestrian is one person: count must be 1, got "
                                    f"{self.count!r}")
            walker_only = [k for k in _WALKER_KEYS if getattr(self, k) != defaults[k]]
            if walker_only:
                raise ScenarioError(
                    f"pedestrian keys {walker_only} apply to walkers (route or waypoints), not "
                    "to replays (use cross_time for those)")


_PEDESTRIAN_FIELDS = {
    "route": TextList(),
    "waypoints": PointList(WORLD_BOUND),
    "start_s": Number(0.0, PATH_BOUND, unit="m"),
    "start_s_std": Number(0.0, 100.0, unit="m"),
    "speed": Number(*WALK_SPEED_RANGE, unit="m/s"),
    "speed_std": Number(0.0, 1.0, unit="m/s"),
    "speed_noise": Number(0.0, 1.0, unit="m/s"),
    "lateral_std": Number(0.0, 2.0, unit="m"),
    "delay": Number(0.0, 120.0, unit="s"),
    "delay_std": Number(0.0, 60.0, unit="s"),
    "delay_max": Number(0.0, 120.0, unit="s", optional=True),
    "pause_rate": Number(0.0, 10.0, unit="1/s"),
    "pause_duration": Interval(0.0, 120.0, unit="s"),
    "stop_at": Number(0.0, PATH_BOUND, unit="m", optional=True),
    "stop_duration": Number(0.0, 120.0, unit="s"),
    "turn_back_at": Number(0.0, PATH_BOUND, lo_open=True, unit="m", optional=True),
    "count": Integer(1, MAX_GROUP),
    "spacing": Number(0.0, 10.0, unit="m"),
    "lateral_spacing": Number(0.0, 5.0, unit="m"),
    "radius": Number(0.0, 1.0, lo_open=True, unit="m"),
    "behaviour": Choice(*BEHAVIOURS),
    "track_t": NumberList(1e4, "s"),
    "track_xy": PointList(WORLD_BOUND),
    "dataset": Text(),
    "crosswalk": Choice(*CROSSWALKS),
    "cross_time": Number(-120.0, 240.0, unit="s"),
    "cross_time_std": Number(0.0, 60.0, unit="s"),
    "track_index": Integer(0, 10**6, optional=True),
    "flip": Flag(),
}
"""Type, finiteness and range of every :class:`PedestrianSpec` field (one checker each)."""

_PEDESTRIAN_DEFAULTS = {f.name: f.default for f in fields(PedestrianSpec)}
_DATASET_KEYS = ("crosswalk", "cross_time", "cross_time_std", "track_index", "flip")
_WALKER_KEYS = ("start_s", "start_s_std", "speed", "speed_std", "speed_noise", "lateral_std",
                "delay", "delay_std", "delay_max", "pause_rate", "pause_duration", "stop_at",
                "stop_duration", "turn_back_at", "spacing", "lateral_spacing")


@dataclass(frozen=True)
class PedestrianTracks:
    """Every pedestrian's true state over an episode, on the simulation grid.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Times [s], ``t[k] = k * dt``.
    states : ndarray, shape (P, T, 4)
        ``[x, y, v, theta]`` [m, m, m/s, rad] (NaN-free; held where inactive).
    active : ndarray of bool, shape (P, T)
        The pedestrian is in the scene (False once it has left at the end of its route).
    radius : ndarray, shape (P,)
        Body radii [m].
    behaviours : tuple of str
        Behaviour label per pedestrian.
    sources : tuple of str
        Per pedestrian: the replayed recording's track id (``"dut/<clip>/<id>"``), or ``""``
        for simulated walkers and given tracks (empty when there are no pedestrians).
    """

    t: np.ndarray
    states: np.ndarray
    active: np.ndarray
    radius: np.ndarray
    behaviours: tuple[str, ...]
    sources: tuple[str, ...] = ()

    @property
    def dt(self) -> float:
        """Grid step [s]."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def n(self) -> int:
        """Number of pedestrians ``P``."""
        return int(self.states.shape[0])

    def index_at(self, time: float) -> int:
        """Grid index of ``time`` [s] (clamped to the grid)."""
        return int(np.clip(round(time / self.dt), 0, len(self.t) - 1)) if self.dt else 0

    def at(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        """States ``(P, 4)`` and active flags ``(P,)`` at ``time`` [s]."""
        k = self.index_at(time)
        return self.states[:, k], self.active[:, k]

    def future(self, ped: int, time: float, horizon: int, ts: float) -> np.ndarray:
        """True states ``(horizon + 1, 4)`` of pedestrian ``ped`` at ``time + j ts`` [s]
        (the last state is held past the end of the grid or of the pedestrian's presence)."""
        times = time + ts * np.arange(horizon + 1)
        idx = np.clip(np.round(times / self.dt).astype(int), 0, len(self.t) - 1)
        act = self.active[ped]
        last = int(np.flatnonzero(act)[-1]) if act.any() else 0
        return self.states[ped, np.minimum(idx, max(last, int(idx[0])))]


def empty_tracks(duration: float, dt: float) -> PedestrianTracks:
    """Tracks with no pedestrian on the grid of ``duration`` [s] and step ``dt`` [s]."""
    n = int(round(duration / dt)) + 1
    return PedestrianTracks(dt * np.arange(n), np.zeros((0, n, 4)), np.zeros((0, n), bool),
                            np.zeros(0), ())


def _route_points(spec: PedestrianSpec, graph: WalkGraph) -> np.ndarray:
    """The walker's polyline ``(K, 2)`` [m] from its route or waypoints (no turning back).

    Raises
    ------
    ScenarioError
        Unknown node, or consecutive route nodes not joined by a walk-graph edge.
    """
    if not spec.route:
        return np.array(spec.waypoints, dtype=float)
    nodes = graph.nodes
    edges = graph.edges
    for name in spec.route:
        if name not in nodes:
            raise ScenarioError(
                f"route node '{name}' is not in map '{graph.name}' (known: {sorted(nodes)})"
            )
    for a, b in zip(spec.route[:-1], spec.route[1:], strict=True):
        if f"{a}->{b}" not in edges:
            raise ScenarioError(
                f"route {list(spec.route)}: no walking strip from '{a}' to '{b}' on map "
                f"'{graph.name}'; consecutive nodes must be joined by an edge (use "
                "'waypoints' for off-map paths)"
            )
    return np.array([nodes[n].xy for n in spec.route], dtype=float)


def route_polyline(spec: PedestrianSpec, graph: WalkGraph) -> np.ndarray:
    """The polyline ``(K, 2)`` [m] a walker follows (``turn_back_at`` folded in).

    Raises
    ------
    ScenarioError
        Unknown node, or consecutive route nodes not joined by a walk-graph edge.
    """
    pts = _route_points(spec, graph)
    if spec.turn_back_at is not None:
        s = _arclength(pts)
        s_tb = float(np.clip(spec.turn_back_at, 1e-3, s[-1]))
        keep = pts[s < s_tb]
        turn = _interp_polyline(pts, s, s_tb)
        pts = np.vstack([keep, turn[None], keep[::-1]])
    return pts


def check_path_positions(spec: PedestrianSpec, graph: WalkGraph) -> np.ndarray:
    """Check a walker's distances along its polyline against the polyline's length.

    ``turn_back_at`` must lie on the route (``(0, L]``, ``L`` its length [m]); ``start_s``
    before the end of the walked polyline (``[0, L_w)``, turning back folded in: a walker
    starting at the end never walks) and ``stop_at`` on it (``[0, L_w]``).

    Returns
    -------
    ndarray, shape (K, 2)
        The walked polyline [m] (:func:`route_polyline`).

    Raises
    ------
    ScenarioFieldError
        A distance beyond its polyline (the message names the key and the length).
    ScenarioError
        The route itself is invalid (:func:`route_polyline`).
    """
    length = float(_arclength(_route_points(spec, graph))[-1])
    pts = route_polyline(spec, graph)
    walked = float(_arclength(pts)[-1])
    path = "along its path" + (" walked to turn_back_at and back" if spec.turn_back_at else "")
    checks = (("turn_back_at", spec.turn_back_at, Number(0.0, length, lo_open=True, unit="m"),
               "along its path"),
              ("start_s", spec.start_s, Number(0.0, walked, hi_open=True, unit="m"), path),
              ("stop_at", spec.stop_at, Number(0.0, walked, unit="m"), path))
    for key, value, check, where in checks:
        if value is not None and not check.accepts(value):
            raise field_error("pedestrian", key, f"{check.expected} ({where})", value)
    return pts


def _arclength(pts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])


def _interp_polyline(pts: np.ndarray, s_pts: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    s = np.clip(s, 0.0, s_pts[-1])
    return np.stack([np.interp(s, s_pts, pts[:, 0]), np.interp(s, s_pts, pts[:, 1])], axis=-1)


#: Half length [m] of the stretch around a polyline corner over which a walker's lateral
#: offset turns from one segment's normal to the next (continuous positions at corners).
CORNER_BLEND = 1.5


def _tangents(pts: np.ndarray, s_pts: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Unit tangents ``(n, 2)`` at arc lengths ``s``, turning linearly in angle over
    ``+-CORNER_BLEND`` [m] around each corner (at most half of each adjacent segment), so that
    an offset ``centre + lateral * normal`` moves continuously (no jump at corners)."""
    seg = np.diff(pts, axis=0)
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    length = np.diff(s_pts)
    knots, values = [0.0], [heading[0]]
    for v in range(1, len(seg)):
        h = min(CORNER_BLEND, 0.5 * length[v - 1], 0.5 * length[v])
        knots += [s_pts[v] - h, s_pts[v] + h]
        values += [heading[v - 1], heading[v]]
    knots.append(s_pts[-1])
    values.append(heading[-1])
    psi = np.interp(s, knots, values)
    return np.stack([np.cos(psi), np.sin(psi)], axis=-1)


def _ou(rng: np.random.Generator, n: int, std: float, tau: float, dt: float) -> np.ndarray:
    """Stationary Ornstein-Uhlenbeck samples ``(n,)`` with std ``std`` and time constant ``tau``."""
    if std <= 0:
        return np.zeros(n)
    a = math.exp(-dt / tau)
    w = rng.normal(0.0, std * math.sqrt(1 - a * a), n)
    out = np.empty(n)
    out[0] = rng.normal(0.0, std)
    for k in range(1, n):
        out[k] = a * out[k - 1] + w[k]
    return out


def _walker(
    spec: PedestrianSpec, pts: np.ndarray, member: int, group_speed: float,
    rng: np.random.Generator, t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(T, 2)`` and active flags ``(T,)`` of one walker."""
    dt = float(t[1] - t[0])
    n = len(t)
    s_pts = _arclength(pts)
    s = spec.start_s - member * spec.spacing + rng.normal(0.0, spec.start_s_std) if \
        spec.start_s_std > 0 else spec.start_s - member * spec.spacing
    s = float(np.clip(s, 0.0, s_pts[-1]))
    if spec.delay_max is not None:
        delay = float(rng.uniform(spec.delay, spec.delay_max))
    else:
        delay = max(0.0, spec.delay + (rng.normal(0.0, spec.delay_std) if spec.delay_std > 0
                                       else 0.0))
    speed_fluct = _ou(rng, n, spec.speed_noise, 2.0, dt)
    lateral = _ou(rng, n, spec.lateral_std, 3.0, dt)
    lateral += (member - (spec.count - 1) / 2) * spec.lateral_spacing
    pause_draw = rng.random(n)
    pause_len = rng.uniform(*spec.pause_duration, n) if spec.pause_rate > 0 else np.zeros(n)
    s_hist = np.empty(n)
    active = np.ones(n, dtype=bool)
    paused_until = delay
    stop_pending = spec.stop_at is not None and s < spec.stop_at
    done = False
    for k in range(n):
        tk = t[k]
        if done:
            active[k] = False
            s_hist[k] = s
            continue
        if tk >= paused_until:
            if spec.pause_rate > 0 and pause_draw[k] < spec.pause_rate * dt:
                paused_until = tk + pause_len[k]
            else:
                v = max(0.1, group_speed + speed_fluct[k])
                s_new = s + v * dt
                if stop_pending and s_new >= spec.stop_at:  # type: ignore[operator]
                    s_new = float(spec.stop_at)  # type: ignore[arg-type]
                    paused_until = tk + dt + spec.stop_duration
                    stop_pending = False
                s = s_new
                if s >= s_pts[-1]:
                    s = float(s_pts[-1])
                    done = True
        s_hist[k] = s
    centre = _interp_polyline(pts, s_pts, s_hist)
    tang = _tangents(pts, s_pts, s_hist)
    normal = np.stack([-tang[:, 1], tang[:, 0]], axis=-1)
    return centre + lateral[:, None] * normal, active


def _states_from_positions(pos: np.ndarray, dt: float, heading0: float) -> np.ndarray:
    """``[x, y, v, theta]`` ``(T, 4)`` from positions ``(T, 2)`` by finite differences over
    0.2 s (heading held while standing)."""
    n = len(pos)
    lag = max(1, int(round(0.2 / dt)))
    vel = np.zeros((n, 2))
    if n > 1:
        back = np.maximum(np.arange(n) - lag, 0)
        span = (np.arange(n) - back) * dt
        span[0] = 1.0
        vel = (pos - pos[back]) / span[:, None]
        vel[0] = vel[1] if n > 1 else 0.0
    return _states_from_velocity(pos, vel, heading0)


def _states_from_velocity(pos: np.ndarray, vel: np.ndarray, heading0: float) -> np.ndarray:
    """``[x, y, v, theta]`` ``(T, 4)`` from positions and velocities (heading held while the
    speed is below 0.05 m/s, starting from ``heading0``)."""
    speed = np.hypot(vel[:, 0], vel[:, 1])
    theta = np.empty(len(pos))
    last = heading0
    for k in range(len(pos)):
        if speed[k] > 0.05:
            last = math.atan2(vel[k, 1], vel[k, 0])
        theta[k] = last
    return np.column_stack([pos, speed, theta])


def _replay_states(tt: np.ndarray, xy: np.ndarray, t: np.ndarray, heading0: float) -> np.ndarray:
    """States of a replayed track on the grid ``t``: positions interpolated, velocities from
    the track's own samples (central differences), so a track that starts or ends inside the
    episode has its recorded speed from its first sample on."""
    tt = np.asarray(tt, float)
    xy = np.asarray(xy, float)
    vel_tt = np.gradient(xy, tt, axis=0) if len(tt) > 2 else np.repeat(
        ((xy[-1] - xy[0]) / (tt[-1] - tt[0]))[None], len(tt), axis=0)
    pos = np.stack([np.interp(t, tt, xy[:, 0]), np.interp(t, tt, xy[:, 1])], axis=-1)
    vel = np.stack([np.interp(t, tt, vel_tt[:, 0]), np.interp(t, tt, vel_tt[:, 1])], axis=-1)
    return _states_from_velocity(pos, vel, heading0)


def _dataset_track(spec: PedestrianSpec, rng: np.random.Generator, seed: int | None,
                   ordinal: int = 0) -> tuple[np.ndarray, np.ndarray, str]:
    """Times, world positions and id of the recorded crossing a dataset replay plays
    (``ordinal``: how many dataset replays of the scenario come before this one)."""
    from scenarios.replays import place_track, replay_candidates

    candidates = replay_candidates(spec.dataset)
    if spec.track_index is not None:
        if spec.track_index >= len(candidates):
            raise ScenarioError(f"track_index {spec.track_index} is out of range: '{spec.dataset}' "
                                f"has {len(candidates)} crossing tracks")
        index = spec.track_index
    elif seed is not None:
        index = (int(seed) + ordinal) % len(candidates)
    else:
        index = int(rng.integers(len(candidates)))
    cross_time = spec.cross_time
    if spec.cross_time_std > 0:
        cross_time += spec.cross_time_std * float(np.clip(rng.normal(), -2.0, 2.0))
    track = candidates[index]
    tt, xy = place_track(track, crosswalk=spec.crosswalk, cross_time=cross_time, flip=spec.flip)
    return tt, xy, track.id




def _source_label(spec: PedestrianSpec) -> str:
    """Short description of a walker's polyline for messages."""
    if spec.route:
        return f"route {list(spec.route)}"
    return f"waypoints from {list(spec.waypoints[0])} to {list(spec.waypoints[-1])}"


def spawn_pedestrians(
    specs: Sequence[PedestrianSpec],
    graph: WalkGraph,
    rng: np.random.Generator,
    *,
    duration: float,
    dt: float,
    seed: int | None = None,
) -> PedestrianTracks:
    """Generate every pedestrian's track for an episode (pure: all randomness from ``rng``).

    Parameters
    ----------
    specs : sequence of PedestrianSpec
        A spec with ``count > 1`` yields ``count`` pedestrians (a group).
    graph : WalkGraph
        Map of the node names in the routes.
    rng : numpy.random.Generator
    duration : float
        Episode length [s] (tracks cover ``[0, duration]``).
    dt : float
        Simulation step [s].
    seed : int or None
        The episode's seed: picks the recorded track of a dataset replay whose
        ``track_index`` is None (``(seed + i) % n_candidates`` for the ``i``-th such replay;
        without a seed, ``rng`` picks it).

    Returns
    -------
    PedestrianTracks

    Raises
    ------
    ScenarioError
        A walker whose route is not on ``graph`` or whose ``start_s``, ``stop_at`` or
        ``turn_back_at`` lies beyond its polyline (named ``pedestrian #i``, counting the specs
        from 1); a non-finite or non-positive ``dt``, or a ``duration`` below it.
    """
    if not (math.isfinite(dt) and dt > 0 and math.isfinite(duration) and duration >= dt):
        raise ScenarioError(f"dt must be finite and > 0 s and duration finite and >= dt, got "
                            f"duration {duration!r} and dt {dt!r}")
    n = int(round(duration / dt)) + 1
    t = dt * np.arange(n)
    states, active, radius, labels, sources = [], [], [], [], []
    n_dataset = 0
    for i, spec in enumerate(specs):
        if spec.track_t or spec.dataset:
            if spec.dataset:
                track_t, track_xy, source = _dataset_track(spec, rng, seed, n_dataset)
                n_dataset += 1
            else:
                track_t, track_xy, source = np.asarray(spec.track_t), np.asarray(spec.track_xy), ""
            heading0 = math.atan2(*(np.subtract(track_xy[1], track_xy[0])[::-1]))
            states.append(_replay_states(track_t, track_xy, t, heading0))
            active.append((t >= track_t[0] - 1e-9) & (t <= track_t[-1] + 1e-9))
            radius.append(spec.radius)
            labels.append("replay")
            sources.append(source)
            continue
        try:
            pts = check_path_positions(spec, graph)
        except ScenarioError as exc:
            raise exc.located(f"pedestrian #{i + 1} ({_source_label(spec)})") from None
        seg0 = pts[1] - pts[0]
        heading0 = math.atan2(seg0[1], seg0[0])
        group_speed = spec.speed
        if spec.speed_std > 0:  # normal truncated at two standard deviations
            z = float(np.clip(rng.normal(), -2.0, 2.0))
            group_speed = spec.speed + spec.speed_std * z
        group_speed = float(np.clip(group_speed, *WALK_SPEED_RANGE))
        for member in range(spec.count):
            pos, act = _walker(spec, pts, member, group_speed, rng, t)
            states.append(_states_from_positions(pos, dt, heading0))
            active.append(act)
            radius.append(spec.radius)
            labels.append(spec.behaviour)
            sources.append("")
    if not states:
        return empty_tracks(duration, dt)
    return PedestrianTracks(t, np.stack(states), np.stack(active), np.array(radius), tuple(labels),
                            tuple(sources))
