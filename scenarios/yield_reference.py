"""Analytic lower bound on the time to goal of a car that yields at every zebra crossing.

The closed-loop runs are slower with pedestrians than on an empty intersection; part of that
delay is unavoidable for any car that respects the pedestrians' right of way on a zebra.
:func:`yield_reference` computes, for one episode seed (the true pedestrian tracks of
:func:`scenarios.closed_loop.episode_tracks`), a lower bound on the time to goal of every car
that follows the ego's reference path and

1. never drives faster than ``ego.ref_speed`` (it may change speed instantly and starts at
   ``ref_speed``: no acceleration limits, hence a lower bound), and
2. obeys the yield rule: its body (the ego's rectangle, :func:`scenarios.geometry.body_corners`,
   on the path pose) never overlaps the road part of a zebra crossing (kerb to kerb) while a
   pedestrian is in conflict with that crossing.

Conflict rule
-------------
Each zebra ``Z`` has an axis ``u`` along its crossing direction (``x`` for the north and south
zebras, ``y`` for the east and west ones, origin at the road's centre line) and a coordinate
``w`` across it. Let ``[u_lo, u_hi]`` be the ego's *corridor* on ``Z``: the projection on ``u``
of the part of the ego body lying inside ``Z``'s road part, over every pose in which the body
overlaps it. An active pedestrian with centre ``(u, w)``, body radius ``r``, speed ``v`` and
heading ``theta`` is *in conflict* with ``Z`` at a time when

* it is **on the zebra**: its disc overlaps the zebra rectangle extended by ``approach`` m
  beyond each kerb along ``u`` (``|u| <= kerb + approach``, ``|w| <= width / 2``; the extension
  stands for "about to step on"), and
* it has **not passed the corridor**:

  - *walking along the crossing* (axial speed ``v_u = v cos(theta - axis)`` with
    ``|v_u| >= still_speed`` and ``|v_u| >= |v_w|``, i.e. heading within 45 degrees of the
    axis): it is clear once it is beyond the corridor's far side in its walking direction by
    more than ``r + margin`` (``u - r > u_hi + margin`` when ``v_u > 0``,
    ``u + r < u_lo - margin`` when ``v_u < 0``). So a pedestrian walking towards the corridor
    is in conflict however far from it it is (it has the right of way over the whole
    crossing), while one beyond the near side walking away from it (it turned back) is clear;
  - *otherwise* (standing, or walking across the zebra's axis, e.g. along the sidewalk past
    the zebra's end): it is clear when it is beyond the corridor on either side by more than
    ``r + margin``, i.e. a standing pedestrian blocks only if it stands in or next to the
    ego's corridor (the lower-bound choice: a pedestrian standing still at the far kerb does
    not force the car to wait).

``still_speed = inf`` treats every pedestrian as standing: the *occupancy-only* variant, in
which a pedestrian blocks only while within ``r + margin`` of the corridor (no right of way
for pedestrians still walking towards it), for comparison.

Time is that of the tracks' grid (nearest sample, as :meth:`PedestrianTracks.at`): a conflict
at sample ``t_k`` blocks ``[t_k - dt / 2, t_k + dt / 2)``; a conflict at the last sample blocks
for ever (the tracks hold their last state) and then ``time_to_goal`` is ``inf``
(:attr:`YieldReference.feasible` is False), e.g. a pedestrian standing in the ego's lane until
the tracks end.

Algorithm
---------
The crossings of the path between the start ``s0`` and the goal are the runs of arc length
(sampled every ``ds``) in which the ego body overlaps a zebra's road part: ``[s_enter,
s_exit]``, front entering to rear leaving. The car drives at ``speed``; before each crossing in
path order it waits (only costing time) for the earliest ``t_enter`` at or after its arrival
such that the whole traversal ``[t_enter, t_enter + (s_exit - s_enter) / speed]`` meets no
blocked time, then goes on to the next crossing and finally to the goal. Arriving earlier at a
crossing is never worse (the car can still wait there), so this greedy schedule is optimal for
the relaxed problem and its time to goal is a lower bound (up to the discretisation: entry
times within ``dt / 2`` of the tracks' grid, traversals located within ``ds`` of arc length).
Crossings whose arc-length intervals overlap (the body on two zebras at once) are scheduled
together: the car may not wait for the second while standing on the first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from scenarios.closed_loop import PATH_MARGIN_BEHIND, ego_route, episode_tracks
from scenarios.errors import ScenarioError
from scenarios.geometry import RoadLayout, body_corners, road_layout
from scenarios.pedestrians import PedestrianTracks
from scenarios.spec import Scenario

STILL_SPEED = 0.2
"""Axial speed [m/s] below which a pedestrian counts as standing (not walking the crossing)."""
PATH_STEP = 0.05
"""Arc-length sampling of the path when locating the crossings [m]."""


# --------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class Crosswalk:
    """The road part of a zebra crossing (kerb to kerb), in the y-up world frame.

    Attributes
    ----------
    name : str
        Arm it lies on: ``"S"``, ``"E"``, ``"N"`` or ``"W"``.
    center : (float, float)
        Centre [m] (on the road's centre line).
    axis : (float, float)
        Unit vector of the crossing direction (``+x`` or ``+y``).
    half_length : float
        Half length along ``axis``: the kerb [m].
    half_width : float
        Half width across ``axis`` [m].
    """

    name: str
    center: tuple[float, float]
    axis: tuple[float, float]
    half_length: float
    half_width: float

    def to_local(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Axis coordinate ``u`` and cross coordinate ``w`` [m] of points ``(..., 2)``."""
        return self.components(np.asarray(xy, float) - np.asarray(self.center))

    def components(self, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Components of vectors ``(..., 2)`` along and across the axis."""
        ax, ay = self.axis
        return vec[..., 0] * ax + vec[..., 1] * ay, -vec[..., 0] * ay + vec[..., 1] * ax


def crosswalks(layout: RoadLayout | None = None) -> tuple[Crosswalk, ...]:
    """The four zebra crossings of the simulated intersection (default :func:`road_layout`)."""
    lay = layout or road_layout()
    c, k, hw = lay.crosswalk_center, lay.kerb, 0.5 * lay.crosswalk_width
    frames = {
        "S": ((0.0, -c), (1.0, 0.0)),
        "E": ((c, 0.0), (0.0, 1.0)),
        "N": ((0.0, c), (1.0, 0.0)),
        "W": ((-c, 0.0), (0.0, 1.0)),
    }
    return tuple(Crosswalk(name, centre, axis, k, hw) for name, (centre, axis) in frames.items())


@dataclass(frozen=True)
class PathCrossing:
    """Where the ego's path traverses a crosswalk.

    Attributes
    ----------
    crosswalk : Crosswalk
    s_enter, s_exit : float
        Arc lengths of the ego centre [m] at which the body first / last overlaps the
        crosswalk's road part.
    u_lo, u_hi : float
        The ego's corridor on the crosswalk axis [m].
    """

    crosswalk: Crosswalk
    s_enter: float
    s_exit: float
    u_lo: float
    u_hi: float

    @property
    def name(self) -> str:
        """The crosswalk's name."""
        return self.crosswalk.name


def _clipped_extent(cw: Crosswalk, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis extent ``[u_min, u_max]`` (each ``(N,)``) of the body inside the crosswalk's strip
    ``|w| <= half_width`` and its road part (NaN where the body does not overlap it).

    The clipped convex polygon's vertices are the corners inside the strip and the crossings of
    the body's edges with the strip's two lines; the road part bounds ``u`` directly.
    """
    u, w = cw.to_local(corners)  # (N, 4)
    hw, eps = cw.half_width, 1e-9
    cand_u = [np.where(np.abs(w) <= hw + eps, u, np.nan)]
    u1, w1 = np.roll(u, -1, axis=1), np.roll(w, -1, axis=1)
    dw = w1 - w
    for line in (-hw, hw):
        with np.errstate(divide="ignore", invalid="ignore"):
            f = (line - w) / dw
        ok = (np.abs(dw) > eps) & (f >= 0.0) & (f <= 1.0)
        cand_u.append(np.where(ok, u + f * (u1 - u), np.nan))
    cand = np.concatenate(cand_u, axis=1)
    missing = np.isnan(cand)
    lo = np.min(np.where(missing, np.inf, cand), axis=1)
    hi = np.max(np.where(missing, -np.inf, cand), axis=1)
    k = cw.half_length
    inside = np.isfinite(lo) & (lo <= k) & (hi >= -k)
    return np.where(inside, np.maximum(lo, -k), np.nan), np.where(inside, np.minimum(hi, k), np.nan)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive index ranges ``(a, b)`` of the runs of True in a 1-D boolean array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


def path_crossings(
    path: object, s_start: float, s_end: float, *, ds: float = PATH_STEP, layout: RoadLayout | None = None
) -> list[PathCrossing]:
    """The crosswalk traversals of the ego body with its centre on ``[s_start, s_end]``.

    Parameters
    ----------
    path : planner.ReferencePath
        Anything with ``pose_at(s) -> (..., 3)``.
    s_start, s_end : float
        Arc-length range of the ego centre [m].
    ds : float
        Sampling step [m] (a traversal is located to within ``ds``).
    layout : RoadLayout or None

    Returns
    -------
    list of PathCrossing
        Sorted by ``s_enter``; a crosswalk traversed twice appears twice.
    """
    _check_positive("ds", ds)
    if not (math.isfinite(s_start) and math.isfinite(s_end) and s_end > s_start):
        raise ScenarioError(f"path_crossings needs finite s_start < s_end, got {s_start}, {s_end}")
    n = int(math.ceil((s_end - s_start) / ds)) + 1
    s = np.linspace(s_start, s_end, n)
    corners = body_corners(np.asarray(path.pose_at(s), float))  # type: ignore[attr-defined]
    out = []
    for cw in crosswalks(layout):
        lo, hi = _clipped_extent(cw, corners)
        for a, b in _runs(~np.isnan(lo)):
            out.append(
                PathCrossing(
                    cw, float(s[a]), float(s[b]), float(np.min(lo[a : b + 1])), float(np.max(hi[a : b + 1]))
                )
            )
    return sorted(out, key=lambda c: c.s_enter)


# --------------------------------------------------------------------------- conflicts
def conflict_mask(
    tracks: PedestrianTracks,
    crossing: PathCrossing,
    *,
    margin: float = 0.5,
    approach: float = 1.0,
    still_speed: float = STILL_SPEED,
) -> np.ndarray:
    """Which pedestrian is in conflict with a crossing at each sample (module docstring rule).

    Parameters
    ----------
    tracks : PedestrianTracks
    crossing : PathCrossing
    margin : float
        Clearance beyond the corridor, on top of the body radius, for a pedestrian to have
        passed [m].
    approach : float
        Extension of the zebra beyond each kerb [m] ("about to step on").
    still_speed : float
        Axial speed below which a pedestrian counts as standing [m/s] (``inf``: everyone, the
        occupancy-only variant).

    Returns
    -------
    ndarray of bool, shape (P, T)
    """
    _check_rule(margin, approach, still_speed)
    cw = crossing.crosswalk
    st = np.asarray(tracks.states, float)
    r = np.asarray(tracks.radius, float)[:, None]
    u, w = cw.to_local(st[..., :2])
    out_u = np.maximum(np.abs(u) - (cw.half_length + approach), 0.0)
    out_w = np.maximum(np.abs(w) - cw.half_width, 0.0)
    on = np.asarray(tracks.active, bool) & (np.hypot(out_u, out_w) < r)
    vu, vw = cw.components(st[..., 2:3] * np.stack([np.cos(st[..., 3]), np.sin(st[..., 3])], -1))
    beyond_hi = u - r - crossing.u_hi > margin
    beyond_lo = crossing.u_lo - (u + r) > margin
    walking = (np.abs(vu) >= still_speed) & (np.abs(vu) >= np.abs(vw))
    clear = np.where(walking, np.where(vu > 0, beyond_hi, beyond_lo), beyond_hi | beyond_lo)
    return on & ~clear


def blocked_intervals(
    tracks: PedestrianTracks,
    crossing: PathCrossing,
    *,
    margin: float = 0.5,
    approach: float = 1.0,
    still_speed: float = STILL_SPEED,
) -> np.ndarray:
    """Times during which some pedestrian is in conflict with a crossing.

    Returns
    -------
    ndarray, shape (n, 2)
        Sorted disjoint half-open intervals ``[start, end)`` [s]: a conflict at sample ``t_k``
        blocks ``[t_k - dt / 2, t_k + dt / 2)``; a run touching the first (last) sample starts
        at ``-inf`` (ends at ``inf``), the tracks holding their first (last) state.
    """
    t = np.asarray(tracks.t, float)
    if tracks.n == 0 or t.size == 0:
        return np.zeros((0, 2))
    any_conflict = np.asarray(
        conflict_mask(tracks, crossing, margin=margin, approach=approach, still_speed=still_speed).any(axis=0)
    )
    half = 0.5 * tracks.dt
    rows = [
        (-math.inf if a == 0 else t[a] - half, math.inf if b == t.size - 1 else t[b] + half)
        for a, b in _runs(any_conflict)
    ]
    return np.array(rows, float).reshape(-1, 2)


def earliest_entry(intervals: np.ndarray, arrival: float, duration: float) -> float:
    """Earliest ``t >= arrival`` with ``[t, t + duration]`` disjoint from ``intervals``.

    Parameters
    ----------
    intervals : ndarray (n, 2)
        Sorted disjoint half-open blocked intervals ``[start, end)`` [s].
    arrival : float
        [s]
    duration : float
        Traversal time [s], >= 0.

    Returns
    -------
    float
        ``inf`` when an unbounded interval blocks.
    """
    t = float(arrival)
    for start, end in np.asarray(intervals, float).reshape(-1, 2):
        if end <= t:
            continue
        if start > t + duration:
            break
        t = float(end)
    return t


# --------------------------------------------------------------------------- result
@dataclass(frozen=True)
class CrossingWait:
    """The bound's schedule at one crossing.

    Attributes
    ----------
    crossing : PathCrossing
    arrival : float
        Time the front would reach the crosswalk driving on at ``speed`` since entering the
        previous crossing (or since the start) [s]; for the later members of a group of
        overlapping crossings (scheduled together), its entry time.
    enter : float
        Time the body enters it (``inf``: never cleared) [s].
    traverse : float
        Time the body overlaps it [s].
    """

    crossing: PathCrossing
    arrival: float
    enter: float
    traverse: float

    @property
    def wait(self) -> float:
        """Time spent waiting before the crossing [s] (``inf``: never cleared)."""
        return 0.0 if self.enter == self.arrival else self.enter - self.arrival


@dataclass(frozen=True)
class YieldReference:
    """Lower bound on the time to goal of a car yielding at the zebras (module docstring).

    Attributes
    ----------
    time_to_goal : float
        The bound [s]; ``inf`` when a crossing stays blocked until the tracks end.
    free_time : float
        Time to goal at ``speed`` without pedestrians [s].
    crossings : tuple of CrossingWait
        Per traversed crosswalk, in path order (only those reached: none after an ``inf``).
    speed, margin, approach, still_speed : float
        The parameters used [m/s, m, m, m/s].
    """

    time_to_goal: float
    free_time: float
    crossings: tuple[CrossingWait, ...]
    speed: float
    margin: float
    approach: float
    still_speed: float

    @property
    def waits(self) -> list[tuple[str, float]]:
        """``(crosswalk name, wait [s])`` per crossing, in path order."""
        return [(c.crossing.name, c.wait) for c in self.crossings]

    @property
    def total_wait(self) -> float:
        """Sum of the waits [s] (``time_to_goal - free_time``)."""
        return self.time_to_goal - self.free_time

    @property
    def ratio(self) -> float:
        """``time_to_goal / free_time``."""
        return self.time_to_goal / self.free_time

    @property
    def feasible(self) -> bool:
        """The goal is reached within the tracks' span (finite bound)."""
        return math.isfinite(self.time_to_goal)


# --------------------------------------------------------------------------- schedule
def _group_entry(
    arrival: float, group: Sequence[PathCrossing], blocked: Sequence[np.ndarray], speed: float
) -> float:
    """Earliest entry time of the first crossing of ``group`` (crossings whose arc-length
    intervals overlap, traversed at ``speed``) that clears every member."""
    s0 = group[0].s_enter
    offsets = [(c.s_enter - s0) / speed for c in group]
    durations = [(c.s_exit - c.s_enter) / speed for c in group]
    t = arrival
    while math.isfinite(t):
        t_new = max(
            earliest_entry(b, t + o, d) - o for b, o, d in zip(blocked, offsets, durations, strict=True)
        )
        if t_new <= t:
            break
        t = t_new
    return t


def _groups(crossings: Sequence[PathCrossing]) -> list[list[int]]:
    """Indices of crossings grouped where their ``[s_enter, s_exit]`` intervals overlap."""
    groups: list[list[int]] = []
    reach = -math.inf
    for i, c in enumerate(crossings):
        if groups and c.s_enter <= reach:
            groups[-1].append(i)
            reach = max(reach, c.s_exit)
        else:
            groups.append([i])
            reach = c.s_exit
    return groups


def yield_reference_from_tracks(
    path: object,
    goal_s: float,
    tracks: PedestrianTracks | None,
    *,
    speed: float,
    s0: float = PATH_MARGIN_BEHIND,
    margin: float = 0.5,
    approach: float = 1.0,
    still_speed: float = STILL_SPEED,
    ds: float = PATH_STEP,
    layout: RoadLayout | None = None,
) -> YieldReference:
    """The yield lower bound for given pedestrian tracks (the core of :func:`yield_reference`).

    Parameters
    ----------
    path : planner.ReferencePath
        The ego's path (anything with ``pose_at``).
    goal_s : float
        Arc length of the goal [m].
    tracks : PedestrianTracks or None
        True pedestrian tracks (None: no pedestrians).
    speed : float
        Speed limit of the car [m/s] (it starts at it).
    s0 : float
        Start arc length [m].
    margin, approach, still_speed : float
        Conflict-rule parameters (module docstring) [m, m, m/s].
    ds : float
        Path sampling step [m].
    layout : RoadLayout or None
        Road geometry (default :func:`scenarios.geometry.road_layout`).

    Returns
    -------
    YieldReference
    """
    _check_positive("speed", speed)
    _check_rule(margin, approach, still_speed)
    if not (math.isfinite(goal_s) and math.isfinite(s0) and goal_s > s0):
        raise ScenarioError(f"the goal must lie ahead of the start, got s0={s0} m, goal_s={goal_s} m")
    crossings = path_crossings(path, s0, goal_s, ds=ds, layout=layout)
    blocked = [
        blocked_intervals(tracks, c, margin=margin, approach=approach, still_speed=still_speed)
        if tracks is not None
        else np.zeros((0, 2))
        for c in crossings
    ]
    t, s, log = 0.0, s0, []
    for group in _groups(crossings):
        first = crossings[group[0]]
        arrival = t + (first.s_enter - s) / speed
        enter = _group_entry(arrival, [crossings[i] for i in group], [blocked[i] for i in group], speed)
        for i in group:  # the group's wait is the first member's; the others follow without one
            c = crossings[i]
            off = (c.s_enter - first.s_enter) / speed
            log.append(
                CrossingWait(
                    c, arrival if i == group[0] else enter + off, enter + off, (c.s_exit - c.s_enter) / speed
                )
            )
        t, s = enter, first.s_enter
        if not math.isfinite(t):
            break  # blocked until the tracks end: the later crossings are never reached
    total = t + (goal_s - s) / speed if math.isfinite(t) else math.inf
    return YieldReference(
        time_to_goal=float(total),
        free_time=(goal_s - s0) / speed,
        crossings=tuple(log),
        speed=float(speed),
        margin=float(margin),
        approach=float(approach),
        still_speed=float(still_speed),
    )


def yield_reference(
    scenario: Scenario,
    seed: int,
    *,
    margin: float = 0.5,
    approach: float = 1.0,
    still_speed: float = STILL_SPEED,
    tracks: PedestrianTracks | None = None,
) -> YieldReference:
    """The yield lower bound of a scenario's episode ``seed``.

    Parameters
    ----------
    scenario : Scenario
        Its ego task gives the path, goal and ``ref_speed``; the car starts at
        :data:`~scenarios.closed_loop.PATH_MARGIN_BEHIND` on the path.
    seed : int
        Episode seed (the pedestrians of :func:`scenarios.closed_loop.episode_tracks`).
    margin, approach, still_speed : float
        Conflict-rule parameters (module docstring) [m, m, m/s].
    tracks : PedestrianTracks or None
        Precomputed tracks of that seed (skips regenerating them).

    Returns
    -------
    YieldReference
    """
    path, goal_s = ego_route(scenario)
    if tracks is None:
        tracks = episode_tracks(scenario, seed)
    return yield_reference_from_tracks(
        path,
        goal_s,
        tracks,
        speed=scenario.ego.ref_speed,
        s0=PATH_MARGIN_BEHIND,
        margin=margin,
        approach=approach,
        still_speed=still_speed,
    )


# --------------------------------------------------------------------------- validation
def _as_float(name: str, value: object) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ScenarioError(f"yield reference: {name} must be a number, got {value!r}") from None


def _check_positive(name: str, value: float) -> None:
    v = _as_float(name, value)
    if not (math.isfinite(v) and v > 0):
        raise ScenarioError(f"yield reference: {name} must be finite and > 0, got {value!r}")


def _check_rule(margin: float, approach: float, still_speed: float) -> None:
    for name, value in (("margin", margin), ("approach", approach)):
        v = _as_float(name, value)
        if not (math.isfinite(v) and v >= 0):
            raise ScenarioError(f"yield reference: {name} must be finite and >= 0, got {value!r}")
    v = _as_float("still_speed", still_speed)
    if not v > 0:  # inf allowed: the occupancy-only variant; 0 would make standing walkers "walk"
        raise ScenarioError(f"yield reference: still_speed must be > 0 (inf allowed), got {still_speed!r}")
