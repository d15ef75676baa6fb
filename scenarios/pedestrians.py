"""Simulated pedestrians: stochastic walkers on the walk graph and replays of given tracks.

Pedestrians do not react to the ego car (the worst case for the planner, and what makes an
oracle predictor possible): a whole episode's pedestrian motion is therefore generated up front
by the pure function :func:`spawn_pedestrians` from the specs (one type per kind of pedestrian,
:mod:`scenarios.pedestrian_specs`) and an explicit ``numpy.random.Generator``, as
:class:`PedestrianTracks` on the simulation time grid. The environment moves its pedestrian
objects along these tracks and checks collisions.

A walker (:class:`~scenarios.pedestrian_specs.WalkerSpec`) follows a polyline (walk-graph nodes
or explicit waypoints) at its own speed, with Ornstein-Uhlenbeck fluctuations of speed and
lateral offset, random pauses, and optional off-nominal behaviour: a stop on the crosswalk
(``stop_at``/``stop_duration``), turning back (``turn_back_at``), crossing outside the zebra
(explicit ``waypoints``), a late start (``delay``). Groups are several members sharing a route
and a speed. A replay plays a given track (:class:`~scenarios.pedestrian_specs.TrackReplaySpec`)
or a recorded crossing (:class:`~scenarios.pedestrian_specs.DatasetReplaySpec`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from prediction.graph import WalkGraph
from scenarios.errors import Number, ScenarioError, field_error
from scenarios.pedestrian_specs import (
    BEHAVIOURS,
    MAX_GROUP,
    PATH_BOUND,
    PEDESTRIAN_KEYS,
    WALK_SPEED_RANGE,
    WORLD_BOUND,
    DatasetReplaySpec,
    PedestrianSpec,
    TrackReplaySpec,
    WalkerSpec,
    pedestrian_spec,
)

__all__ = [
    "BEHAVIOURS",
    "MAX_GROUP",
    "PATH_BOUND",
    "PEDESTRIAN_KEYS",
    "WALK_SPEED_RANGE",
    "WORLD_BOUND",
    "DatasetReplaySpec",
    "PedestrianSpec",
    "PedestrianTracks",
    "TrackReplaySpec",
    "WalkerSpec",
    "check_path_positions",
    "empty_tracks",
    "pedestrian_spec",
    "route_polyline",
    "spawn_pedestrians",
]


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

    @cached_property
    def dt(self) -> float:
        """Grid step [s]."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def n(self) -> int:
        """Number of pedestrians ``P``."""
        return int(self.states.shape[0])

    def index_at(self, time: float) -> int:
        """Grid index of ``time`` [s] (nearest sample, clamped to the grid)."""
        dt = self.dt
        return min(max(round(time / dt), 0), len(self.t) - 1) if dt else 0

    def indices_at(self, times: np.ndarray) -> np.ndarray:
        """Grid indices ``(n,)`` of ``times`` [s] (:meth:`index_at` of each)."""
        return np.array([self.index_at(float(x)) for x in times], dtype=int)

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
    return PedestrianTracks(dt * np.arange(n), np.zeros((0, n, 4)), np.zeros((0, n), bool), np.zeros(0), ())


def _route_points(spec: WalkerSpec, graph: WalkGraph) -> np.ndarray:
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
            raise ScenarioError(f"route node '{name}' is not in map '{graph.name}' (known: {sorted(nodes)})")
    for a, b in zip(spec.route[:-1], spec.route[1:], strict=True):
        if f"{a}->{b}" not in edges:
            raise ScenarioError(
                f"route {list(spec.route)}: no walking strip from '{a}' to '{b}' on map "
                f"'{graph.name}'; consecutive nodes must be joined by an edge (use "
                "'waypoints' for off-map paths)"
            )
    return np.array([nodes[n].xy for n in spec.route], dtype=float)


def route_polyline(spec: WalkerSpec, graph: WalkGraph) -> np.ndarray:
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


def check_path_positions(spec: WalkerSpec, graph: WalkGraph) -> np.ndarray:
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
    checks = (
        ("turn_back_at", spec.turn_back_at, Number(0.0, length, lo_open=True, unit="m"), "along its path"),
        ("start_s", spec.start_s, Number(0.0, walked, hi_open=True, unit="m"), path),
        ("stop_at", spec.stop_at, Number(0.0, walked, unit="m"), path),
    )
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
    spec: WalkerSpec,
    pts: np.ndarray,
    member: int,
    group_speed: float,
    rng: np.random.Generator,
    t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(T, 2)`` and active flags ``(T,)`` of one walker."""
    dt = float(t[1] - t[0])
    n = len(t)
    s_pts = _arclength(pts)
    s = (
        spec.start_s - member * spec.spacing + rng.normal(0.0, spec.start_s_std)
        if spec.start_s_std > 0
        else spec.start_s - member * spec.spacing
    )
    s = float(np.clip(s, 0.0, s_pts[-1]))
    if spec.delay_max is not None:
        delay = float(rng.uniform(spec.delay, spec.delay_max))
    else:
        delay = max(0.0, spec.delay + (rng.normal(0.0, spec.delay_std) if spec.delay_std > 0 else 0.0))
    speed = np.maximum(0.1, group_speed + _ou(rng, n, spec.speed_noise, 2.0, dt))
    lateral = _ou(rng, n, spec.lateral_std, 3.0, dt)
    lateral += (member - (spec.count - 1) / 2) * spec.lateral_spacing
    pause_draw = rng.random(n)
    pause_len = rng.uniform(*spec.pause_duration, n) if spec.pause_rate > 0 else np.zeros(n)
    pauses = pause_draw < spec.pause_rate * dt if spec.pause_rate > 0 else np.zeros(n, bool)
    s_hist, active = _walk(spec, s, float(s_pts[-1]), delay, speed, pauses, pause_len, t)
    centre = _interp_polyline(pts, s_pts, s_hist)
    tang = _tangents(pts, s_pts, s_hist)
    normal = np.stack([-tang[:, 1], tang[:, 0]], axis=-1)
    return centre + lateral[:, None] * normal, active


def _walk(
    spec: WalkerSpec,
    s: float,
    s_end: float,
    delay: float,
    speed: np.ndarray,
    pauses: np.ndarray,
    pause_len: np.ndarray,
    t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Distances along the polyline ``(T,)`` [m] and active flags ``(T,)`` of a walker starting
    at ``s`` [m] after ``delay`` [s], walking at ``speed`` [m/s] per sample, pausing where
    ``pauses`` for ``pause_len`` [s], stopping at ``stop_at`` and leaving at ``s_end`` [m]."""
    dt = float(t[1] - t[0])
    n = len(t)
    s_hist = np.empty(n)
    active = np.ones(n, dtype=bool)
    paused_until = delay
    stop_at = math.inf if spec.stop_at is None else spec.stop_at
    stop_pending = s < stop_at
    for k in range(n):
        tk = t[k]
        if active[k] and tk >= paused_until:  # not yet left, not standing
            if pauses[k]:
                paused_until = tk + pause_len[k]
            else:
                s_new = s + speed[k] * dt
                if stop_pending and s_new >= stop_at:
                    s_new = float(stop_at)
                    paused_until = tk + dt + spec.stop_duration
                    stop_pending = False
                s = s_new
                if s >= s_end:
                    s = s_end
                    active[k + 1 :] = False
        s_hist[k] = s
    return s_hist, active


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
    vel_tt = (
        np.gradient(xy, tt, axis=0)
        if len(tt) > 2
        else np.repeat(((xy[-1] - xy[0]) / (tt[-1] - tt[0]))[None], len(tt), axis=0)
    )
    pos = np.stack([np.interp(t, tt, xy[:, 0]), np.interp(t, tt, xy[:, 1])], axis=-1)
    vel = np.stack([np.interp(t, tt, vel_tt[:, 0]), np.interp(t, tt, vel_tt[:, 1])], axis=-1)
    return _states_from_velocity(pos, vel, heading0)


def _dataset_track(
    spec: DatasetReplaySpec, rng: np.random.Generator, seed: int | None, ordinal: int = 0
) -> tuple[np.ndarray, np.ndarray, str]:
    """Times, world positions and id of the recorded crossing a dataset replay plays
    (``ordinal``: how many dataset replays of the scenario come before this one)."""
    from scenarios.replays import place_track, replay_candidates

    candidates = replay_candidates(spec.dataset)
    if spec.track_index is not None:
        if spec.track_index >= len(candidates):
            raise ScenarioError(
                f"track_index {spec.track_index} is out of range: '{spec.dataset}' "
                f"has {len(candidates)} crossing tracks"
            )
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


def _source_label(spec: WalkerSpec) -> str:
    """Short description of a walker's polyline for messages."""
    if spec.route:
        return f"route {list(spec.route)}"
    return f"waypoints from {list(spec.waypoints[0])} to {list(spec.waypoints[-1])}"


@dataclass
class _Tracks:
    """Per-pedestrian rows of :class:`PedestrianTracks` being collected."""

    t: np.ndarray
    dt: float
    states: list[np.ndarray]
    active: list[np.ndarray]
    radius: list[float]
    labels: list[str]
    sources: list[str]

    def add(
        self, states: np.ndarray, active: np.ndarray, radius: float, label: str, source: str = ""
    ) -> None:
        self.states.append(states)
        self.active.append(active)
        self.radius.append(radius)
        self.labels.append(label)
        self.sources.append(source)


def _add_replay(out: _Tracks, track_t: np.ndarray, track_xy: np.ndarray, radius: float, source: str) -> None:
    """One replayed pedestrian: present from its first to its last sample."""
    t = out.t
    heading0 = math.atan2(*(np.subtract(track_xy[1], track_xy[0])[::-1]))
    out.add(
        _replay_states(track_t, track_xy, t, heading0),
        (t >= track_t[0] - 1e-9) & (t <= track_t[-1] + 1e-9),
        radius,
        "replay",
        source,
    )


def _add_walkers(
    out: _Tracks, spec: WalkerSpec, graph: WalkGraph, rng: np.random.Generator, number: int
) -> None:
    """The ``count`` members of a walker spec (the ``number``-th spec, from 1, for messages)."""
    try:
        pts = check_path_positions(spec, graph)
    except ScenarioError as exc:
        raise exc.located(f"pedestrian #{number} ({_source_label(spec)})") from None
    seg0 = pts[1] - pts[0]
    heading0 = math.atan2(seg0[1], seg0[0])
    group_speed = spec.speed
    if spec.speed_std > 0:  # normal truncated at two standard deviations
        z = float(np.clip(rng.normal(), -2.0, 2.0))
        group_speed = spec.speed + spec.speed_std * z
    group_speed = float(np.clip(group_speed, *WALK_SPEED_RANGE))
    for member in range(spec.count):
        pos, act = _walker(spec, pts, member, group_speed, rng, out.t)
        out.add(_states_from_positions(pos, out.dt, heading0), act, spec.radius, spec.behaviour)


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
        A walker with ``count > 1`` yields ``count`` pedestrians (a group).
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
        raise ScenarioError(
            f"dt must be finite and > 0 s and duration finite and >= dt, got "
            f"duration {duration!r} and dt {dt!r}"
        )
    n = int(round(duration / dt)) + 1
    out = _Tracks(dt * np.arange(n), dt, [], [], [], [], [])
    n_dataset = 0
    for i, spec in enumerate(specs):
        if isinstance(spec, DatasetReplaySpec):
            track_t, track_xy, source = _dataset_track(spec, rng, seed, n_dataset)
            n_dataset += 1
            _add_replay(out, track_t, track_xy, spec.radius, source)
        elif isinstance(spec, TrackReplaySpec):
            _add_replay(out, np.asarray(spec.track_t), np.asarray(spec.track_xy), spec.radius, "")
        elif isinstance(spec, WalkerSpec):
            _add_walkers(out, spec, graph, rng, i + 1)
        else:
            raise ScenarioError(f"pedestrian #{i + 1}: not a pedestrian spec kind, got {type(spec).__name__}")
    if not out.states:
        return empty_tracks(duration, dt)
    return PedestrianTracks(
        out.t,
        np.stack(out.states),
        np.stack(out.active),
        np.array(out.radius),
        tuple(out.labels),
        tuple(out.sources),
    )
