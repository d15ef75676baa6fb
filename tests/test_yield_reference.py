"""Tests of the analytic yield lower bound (scenarios/yield_reference.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from scenarios.closed_loop import PATH_MARGIN_BEHIND, ego_route, episode_tracks
from scenarios.errors import ScenarioError
from scenarios.geometry import road_layout
from scenarios.pedestrians import PedestrianTracks
from scenarios.spec import load_scenario
from scenarios.yield_reference import (
    blocked_intervals,
    earliest_entry,
    path_crossings,
    yield_reference,
    yield_reference_from_tracks,
)

DT = 0.05
RADIUS = 0.3
SPEED = 8.0
Y_ZEBRA_S = -12.75  # south zebra centre line
S_ENTER_S = 51.0 - (12.75 + 1.5 + 2.5)  # straight path starts at y = -51: front on the zebra


@pytest.fixture(scope="module")
def straight():
    """The straight route's path and goal arc length."""
    return ego_route(load_scenario("crossing_straight"))


def _tracks(
    x: np.ndarray, y: np.ndarray, v: np.ndarray, theta: np.ndarray, active: np.ndarray | None = None
) -> PedestrianTracks:
    """One pedestrian's tracks on the 0.05 s grid from per-sample arrays."""
    n = len(x)
    states = np.stack([x, y, v, theta], axis=-1)[None].astype(float)
    act = np.ones((1, n), bool) if active is None else np.asarray(active, bool)[None]
    return PedestrianTracks(
        t=DT * np.arange(n), states=states, active=act, radius=np.array([RADIUS]), behaviours=("nominal",)
    )


def _walker(x0: float, vx: float, duration: float = 20.0, y: float = Y_ZEBRA_S) -> PedestrianTracks:
    """A pedestrian walking along x at constant ``vx`` (held at rest when ``vx == 0``)."""
    t = DT * np.arange(int(round(duration / DT)) + 1)
    n = len(t)
    theta = 0.0 if vx >= 0 else math.pi
    return _tracks(x0 + vx * t, np.full(n, y), np.full(n, abs(vx)), np.full(n, theta))


def _bound(path, goal_s, tracks, **kw):
    return yield_reference_from_tracks(path, goal_s, tracks, speed=SPEED, s0=PATH_MARGIN_BEHIND, **kw)


# --------------------------------------------------------------------------- geometry
@pytest.mark.parametrize(
    ("route", "names"), [("straight", ["S", "N"]), ("left", ["S", "W"]), ("right", ["S", "E"])]
)
def test_path_crossings_per_route(route: str, names: list[str]) -> None:
    scenario = {
        "straight": "crossing_straight",
        "left": "left_turn_crosswalk",
        "right": "right_turn_crosswalk",
    }[route]
    path, goal_s = ego_route(load_scenario(scenario))
    crossings = path_crossings(path, PATH_MARGIN_BEHIND, goal_s)
    assert [c.name for c in crossings] == names
    for c in crossings:
        # a 5 m body over a 3 m zebra: 8 m of centre travel (a bit more on a turn)
        assert 8.0 - 0.06 <= c.s_exit - c.s_enter <= 8.6
        assert c.u_hi - c.u_lo >= 2.0 - 1e-9


def test_straight_crossing_corridor_is_the_lane(straight) -> None:
    path, goal_s = straight
    south = path_crossings(path, PATH_MARGIN_BEHIND, goal_s)[0]
    assert south.s_enter == pytest.approx(S_ENTER_S, abs=0.05)
    assert south.s_exit == pytest.approx(S_ENTER_S + 8.0, abs=0.05)
    assert (south.u_lo, south.u_hi) == pytest.approx((1.0, 3.0), abs=1e-9)


# --------------------------------------------------------------------------- schedule
def test_earliest_entry() -> None:
    blocked = np.array([[1.0, 2.0], [2.5, 4.0]])
    assert earliest_entry(blocked, 0.0, 0.4) == 0.0
    assert earliest_entry(blocked, 0.0, 1.5) == 4.0  # does not fit in the 0.5 s gap either
    assert earliest_entry(blocked, 1.5, 0.3) == 2.0  # fits in the gap
    assert earliest_entry(blocked, 4.5, 1.0) == 4.5
    assert earliest_entry(np.array([[1.0, math.inf]]), 0.0, 2.0) == math.inf


def test_no_pedestrians_is_the_free_time(straight) -> None:
    path, goal_s = straight
    free = (goal_s - PATH_MARGIN_BEHIND) / SPEED
    assert _bound(path, goal_s, None).time_to_goal == pytest.approx(free, abs=1e-12)
    res = yield_reference(load_scenario("empty"), 0)
    assert res.time_to_goal == pytest.approx(res.free_time, abs=1e-12)
    assert res.free_time == pytest.approx(free, abs=1e-12)
    assert res.ratio == pytest.approx(1.0) and res.feasible
    assert [w for _, w in res.waits] == [0.0, 0.0]


def test_walker_across_the_lane_analytic(straight) -> None:
    """A pedestrian walking west -> east at 1 m/s along the south zebra from x = -8 blocks the
    car until it is past the lane's far edge (x = 3) by radius + margin."""
    path, goal_s = straight
    margin = 0.5
    res = _bound(path, goal_s, _walker(-8.0, 1.0, duration=16.0), margin=margin)
    t_clear = (3.0 + RADIUS + margin) - (-8.0)  # [s] at 1 m/s
    expected = t_clear + (goal_s - S_ENTER_S) / SPEED
    assert abs(res.time_to_goal - expected) <= DT / 2 + 0.05 / SPEED + 1e-9
    south, north = res.crossings
    assert south.arrival == pytest.approx((S_ENTER_S - PATH_MARGIN_BEHIND) / SPEED, abs=0.01)
    assert south.wait == pytest.approx(t_clear - south.arrival, abs=DT / 2 + 1e-9)
    assert north.wait == 0.0
    assert res.total_wait == pytest.approx(south.wait, abs=1e-9)


def test_walker_already_past_or_walking_away_does_not_block(straight) -> None:
    path, goal_s = straight
    free = (goal_s - PATH_MARGIN_BEHIND) / SPEED
    # past the far edge (x = 3) by more than radius + margin, walking on
    assert _bound(path, goal_s, _walker(3.9, 1.0)).time_to_goal == pytest.approx(free)
    # beyond the near edge (x = 1), walking away from the lane (turned back)
    assert _bound(path, goal_s, _walker(-0.3, -1.0)).time_to_goal == pytest.approx(free)
    # the same place walking towards the lane does block, until past x = 3 + radius + margin
    res = _bound(path, goal_s, _walker(-0.3, 1.0))
    assert res.crossings[0].enter == pytest.approx(3.0 + RADIUS + 0.5 + 0.3, abs=DT / 2 + 1e-9)


def test_walker_approaching_from_the_far_side_blocks_until_past(straight) -> None:
    path, goal_s = straight
    res = _bound(path, goal_s, _walker(8.0, -1.0), margin=0.5)
    t_clear = 8.0 - (1.0 - RADIUS - 0.5)  # past the near edge x = 1 going west
    assert res.crossings[0].enter == pytest.approx(t_clear, abs=DT / 2 + 1e-9)


def test_standing_pedestrian_rule(straight) -> None:
    path, goal_s = straight
    free = (goal_s - PATH_MARGIN_BEHIND) / SPEED
    # standing on the zebra in the ego's lane until the tracks end: never cleared
    res = _bound(path, goal_s, _walker(2.0, 0.0))
    assert res.time_to_goal == math.inf and not res.feasible
    assert [c.crossing.name for c in res.crossings] == ["S"]  # the north zebra is never reached
    # standing in the far lane, clear of the corridor by more than radius + margin: no wait
    assert _bound(path, goal_s, _walker(-3.0, 0.0)).time_to_goal == pytest.approx(free)
    # standing in the lane for 6 s, then gone: the car enters when it leaves
    x = _walker(2.0, 0.0)
    leaves = x.t >= 6.0
    gone = PedestrianTracks(x.t, x.states, ~leaves[None], x.radius, x.behaviours)
    res = _bound(path, goal_s, gone)
    assert res.crossings[0].enter == pytest.approx(6.0 - DT / 2)


def test_sidewalk_walker_past_the_zebra_end_does_not_block(straight) -> None:
    """Walking north on the east sidewalk across the zebra's extended end: no axial motion."""
    path, goal_s = straight
    t = DT * np.arange(401)
    n = len(t)
    tracks = _tracks(np.full(n, 7.25), -20.0 + 1.3 * t, np.full(n, 1.3), np.full(n, math.pi / 2))
    assert _bound(path, goal_s, tracks).total_wait == pytest.approx(0.0)


def test_pedestrian_off_the_zebra_does_not_block(straight) -> None:
    path, goal_s = straight
    # walking across the road 3 m south of the zebra (jaywalking): not a zebra conflict
    assert _bound(path, goal_s, _walker(-8.0, 1.0, y=Y_ZEBRA_S - 5.0)).total_wait == pytest.approx(0.0)


def test_occupancy_only_variant_is_smaller(straight) -> None:
    path, goal_s = straight
    # walking west from x = 9.5: on the zebra (x < 7 + radius) when the car arrives (3.7 s)
    # but within radius + margin of the lane only from 5.7 s, after the car has passed
    tracks = _walker(9.5, -1.0)
    strict = _bound(path, goal_s, tracks)
    occupancy = _bound(path, goal_s, tracks, still_speed=math.inf)
    assert occupancy.total_wait == pytest.approx(0.0)
    assert strict.crossings[0].enter == pytest.approx(9.5 - (1.0 - RADIUS - 0.5), abs=DT / 2 + 1e-9)


def test_overlapping_crossings_are_scheduled_together(straight) -> None:
    """With zebras 0.2 m apart the body overlaps two at once: the car may not wait for the
    second one while standing on the first (here blocked from 6.3 s until the tracks end)."""
    path, goal_s = straight
    layout = replace(road_layout(), crosswalk_center=1.6)  # S: y in [-3.1, -0.1], N: [0.1, 3.1]
    assert [c.name for c in path_crossings(path, PATH_MARGIN_BEHIND, goal_s, layout=layout)] == [
        "E",
        "S",
        "N",
    ]  # the E zebra now spans x in [0.1, 3.1]: the whole lane
    t = DT * np.arange(401)
    n = len(t)
    # standing next to the lane (x = 3.5, within radius + margin) on N until 6 s, on S from 6.3 s
    states = np.zeros((2, n, 4))
    states[:, :, 0] = 3.5
    states[0, :, 1], states[1, :, 1] = 1.6, -1.6
    active = np.stack([t < 6.0, t >= 6.3])
    tracks = PedestrianTracks(
        t=t, states=states, active=active, radius=np.full(2, RADIUS), behaviours=("nominal", "nominal")
    )
    res = yield_reference_from_tracks(path, goal_s, tracks, speed=SPEED, layout=layout)
    assert res.time_to_goal == math.inf
    # without the second pedestrian the car enters the group when N clears
    one = PedestrianTracks(
        t=t, states=states[:1], active=active[:1], radius=np.full(1, RADIUS), behaviours=("nominal",)
    )
    res = yield_reference_from_tracks(path, goal_s, one, speed=SPEED, layout=layout)
    east, south, north = res.crossings
    assert north.enter == pytest.approx(6.0 - DT / 2)
    assert east.wait > 0 and south.wait == 0 and north.wait == 0
    assert north.enter - east.enter == pytest.approx((north.crossing.s_enter - east.crossing.s_enter) / SPEED)


# --------------------------------------------------------------------------- library
def _assert_schedule_clear(res, tracks) -> None:
    """Every traversal ``[enter, enter + traverse]`` misses the crossing's blocked intervals."""
    for c in res.crossings:
        if not math.isfinite(c.enter):
            continue
        assert c.enter >= c.arrival - 1e-12
        blocked = blocked_intervals(
            tracks, c.crossing, margin=res.margin, approach=res.approach, still_speed=res.still_speed
        )
        hit = (blocked[:, 0] < c.enter + c.traverse) & (blocked[:, 1] > c.enter)
        assert not hit.any()


def test_crossing_straight_seeds_sane() -> None:
    scenario = load_scenario("crossing_straight")
    for seed in range(5):
        tracks = episode_tracks(scenario, seed)
        res = yield_reference(scenario, seed, tracks=tracks)
        assert res.free_time <= res.time_to_goal <= 1.6 * res.free_time
        assert res.time_to_goal > res.free_time  # the pedestrian crosses as the ego arrives
        _assert_schedule_clear(res, tracks)


@pytest.mark.parametrize("name", ["group_crossing", "left_turn_crosswalk", "right_turn_crosswalk"])
def test_library_schedules_clear(name: str) -> None:
    scenario = load_scenario(name)
    for seed in range(2):
        tracks = episode_tracks(scenario, seed)
        _assert_schedule_clear(yield_reference(scenario, seed, tracks=tracks), tracks)


def test_monotone_in_margin_and_approach() -> None:
    scenario = load_scenario("several_pedestrians")
    for seed in range(3):
        tracks = episode_tracks(scenario, seed)
        by_margin = [
            yield_reference(scenario, seed, margin=m, tracks=tracks).time_to_goal
            for m in (0.0, 0.25, 0.5, 1.0, 2.0)
        ]
        assert np.all(np.diff(by_margin) >= 0)
        by_approach = [
            yield_reference(scenario, seed, approach=a, tracks=tracks).time_to_goal
            for a in (0.0, 0.5, 1.0, 2.0)
        ]
        assert np.all(np.diff(by_approach) >= 0)


# --------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "kw",
    [
        {"margin": -0.1},
        {"margin": math.nan},
        {"approach": -1.0},
        {"approach": math.inf},
        {"still_speed": -0.2},
        {"still_speed": 0.0},
        {"margin": "big"},
    ],
)
def test_bad_rule_parameters(kw: dict, straight) -> None:
    path, goal_s = straight
    with pytest.raises(ScenarioError):
        _bound(path, goal_s, None, **kw)


def test_bad_task(straight) -> None:
    path, goal_s = straight
    with pytest.raises(ScenarioError, match="speed"):
        yield_reference_from_tracks(path, goal_s, None, speed=0.0)
    with pytest.raises(ScenarioError, match="goal"):
        yield_reference_from_tracks(path, 4.0, None, speed=SPEED, s0=5.0)
    with pytest.raises(ScenarioError, match="ds"):
        yield_reference_from_tracks(path, goal_s, None, speed=SPEED, ds=0.0)
