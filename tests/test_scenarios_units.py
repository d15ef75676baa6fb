"""Unit tests of the scenarios package: pedestrians, scenario files, env, predictors, logs."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest

from planner import mahalanobis_radius
from prediction.contract import Prediction
from scenarios import (
    PedestrianSpec,
    Scenario,
    ScenarioError,
    load_episode,
    load_scenario,
    run_episode,
    spawn_pedestrians,
    walk_graph,
)
from scenarios.closed_loop import default_planner, ego_clearance, ego_route
from scenarios.pedestrians import (
    PEDESTRIAN_KEYS,
    DatasetReplaySpec,
    TrackReplaySpec,
    WalkerSpec,
    pedestrian_spec,
)
from scenarios.predictors import (
    StaticPredictor,
    make_predictor,
    vehicle_prediction,
)
from scenarios.spec import scenario_from_dict

CROSS = WalkerSpec(
    route=("S_w", "X_S_w", "X_S_e", "S_e"), start_s=30.0, speed_std=0.2, delay_std=0.5, start_s_std=0.5
)


# --------------------------------------------------------------------------- pedestrians
def test_spawn_is_pure_and_seeded():
    g = walk_graph()
    a = spawn_pedestrians([CROSS], g, np.random.default_rng(4), duration=10, dt=0.05)
    b = spawn_pedestrians([CROSS], g, np.random.default_rng(4), duration=10, dt=0.05)
    c = spawn_pedestrians([CROSS], g, np.random.default_rng(5), duration=10, dt=0.05)
    np.testing.assert_array_equal(a.states, b.states)
    assert not np.allclose(a.states, c.states)
    assert a.states.shape == (1, 201, 4)


def test_walker_follows_route_at_its_speed():
    spec = WalkerSpec(route=("X_S_w", "X_S_e"), speed=1.2, speed_std=0.0, speed_noise=0.0, lateral_std=0.0)
    tr = spawn_pedestrians([spec], walk_graph(), np.random.default_rng(0), duration=5, dt=0.05)
    xy = tr.states[0, :, :2]
    np.testing.assert_allclose(xy[:, 1], xy[0, 1], atol=1e-9)  # stays on the crossing line
    np.testing.assert_allclose(xy[-1, 0] - xy[0, 0], 1.2 * 5.0, atol=0.1)
    np.testing.assert_allclose(np.median(tr.states[0, 10:, 2]), 1.2, atol=1e-6)
    assert abs(tr.states[0, -1, 3]) < 1e-6  # heading east


def test_stop_turn_back_late_start_and_leaving():
    g = walk_graph()
    rng = np.random.default_rng(0)
    base = {"route": ("X_S_w", "X_S_e", "S_e"), "speed_std": 0.0, "speed_noise": 0.0, "lateral_std": 0.0}
    stop = WalkerSpec(**base, stop_at=5.0, stop_duration=2.0, behaviour="stop_on_crosswalk")
    late = WalkerSpec(**base, delay=3.0, behaviour="late_start")
    back = WalkerSpec(**base, turn_back_at=6.0, behaviour="turn_back")
    tr = spawn_pedestrians([stop, late, back], g, rng, duration=40, dt=0.1)
    k = tr.index_at
    # the stopper stands at s = 5 m for 2 s
    x_stop = tr.states[0, k(5.0 / 1.3 + 0.2) : k(5.0 / 1.3 + 1.8), 0]
    assert np.ptp(x_stop) < 1e-6
    # the late starter has not moved during its delay, then walks
    assert np.ptp(tr.states[1, : k(2.9), 0]) < 1e-9 and tr.states[1, k(5.0), 2] > 1.0
    # the turner goes back west after 6 m
    assert tr.states[2, k(8.0), 0] < tr.states[2, k(5.0), 0]
    assert math.cos(tr.states[2, k(8.0), 3]) < -0.9
    # everyone has left (end of route) by 40 s
    assert not tr.active[:, -1].any()


def test_uniform_delay_spreads_start_times_over_its_range():
    spec = WalkerSpec(
        route=("X_S_w", "X_S_e"), speed_std=0.0, speed_noise=0.0, lateral_std=0.0, delay=2.0, delay_max=10.0
    )
    rng = np.random.default_rng(7)
    starts = []
    for _ in range(60):
        tr = spawn_pedestrians([spec], walk_graph(), rng, duration=14, dt=0.1)
        moving = np.flatnonzero(np.abs(tr.states[0, :, 0] - tr.states[0, 0, 0]) > 1e-9)
        starts.append(tr.t[moving[0]])
    starts = np.array(starts)
    assert starts.min() >= 2.0 and starts.max() <= 10.0 + 0.2
    # uniform on [2, 10]: mean 6, std 8 / sqrt(12) = 2.31 (a normal draw or a constant fails)
    assert abs(starts.mean() - 6.0) < 0.9 and 1.7 < starts.std() < 2.9
    with pytest.raises(ScenarioError, match="delay_max"):
        WalkerSpec(route=("X_S_w", "X_S_e"), delay=3.0, delay_max=1.0)
    with pytest.raises(ScenarioError, match="exclude each other"):
        WalkerSpec(route=("X_S_w", "X_S_e"), delay_std=0.5, delay_max=4.0)
    with pytest.raises(ScenarioError, match="not to replays"):
        pedestrian_spec(track_t=(0.0, 1.0), track_xy=((0.0, 0.0), (1.0, 0.0)), delay_max=4.0)


def test_group_members_are_spaced():
    spec = WalkerSpec(
        route=("S_w", "X_S_w", "X_S_e", "S_e"),
        start_s=30,
        count=3,
        spacing=1.0,
        lateral_spacing=0.7,
        lateral_std=0.0,
    )
    tr = spawn_pedestrians([spec], walk_graph(), np.random.default_rng(1), duration=3, dt=0.1)
    assert tr.n == 3
    d = np.hypot(*(tr.states[0, 0, :2] - tr.states[1, 0, :2]))
    assert 0.8 < d < 1.6


@pytest.mark.parametrize("name", ["group_crossing", "several_pedestrians", "turn_back"])
def test_walkers_move_continuously_round_corners(name):
    # a lateral offset (group member, lateral noise) must not jump at route corners: a jump
    # reads as a 10-30 m/s pedestrian and sends the predictor back across the road
    sc = load_scenario(name)
    for seed in range(3):
        tr = spawn_pedestrians(
            sc.pedestrians, walk_graph(), np.random.default_rng(seed), duration=sc.duration, dt=sc.sim_dt
        )
        step = np.hypot(*np.diff(tr.states[..., :2], axis=1).transpose(2, 0, 1)) / sc.sim_dt
        step = np.where(tr.active[:, 1:] & tr.active[:, :-1], step, 0.0)
        assert step.max() < 3.0, f"seed {seed}: a walker moved at {step.max():.1f} m/s"
        assert tr.states[..., 2].max() < 3.0


def test_replay_interpolates_track():
    spec = TrackReplaySpec(track_t=(1.0, 3.0), track_xy=((0.0, 0.0), (2.0, 0.0)), behaviour="replay")
    tr = spawn_pedestrians([spec], walk_graph(), np.random.default_rng(0), duration=5, dt=0.1)
    assert not tr.active[0, tr.index_at(0.5)] and tr.active[0, tr.index_at(2.0)]
    np.testing.assert_allclose(tr.states[0, tr.index_at(2.0), :3], [1.0, 0.0, 1.0], atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({}, "exactly one of"),
        ({"route": ("S_w",)}, "at least 2 nodes"),
        ({"route": ("S_w", "X_S_w"), "speed": -1.0}, r"speed must be a finite number in \[0.4, 2.5\] m/s"),
        ({"route": ("S_w", "X_S_w"), "behaviour": "dance"}, "behaviour must be one of"),
        ({"track_t": (0.0, 1.0), "track_xy": ((0, 0),)}, "must match"),
    ],
)
def test_bad_pedestrian_specs(kwargs, match):
    with pytest.raises(ScenarioError, match=match):
        pedestrian_spec(**kwargs)


def test_a_table_becomes_the_spec_kind_its_source_names():
    route = ("S_w", "X_S_w")
    walker = pedestrian_spec(route=list(route), speed=1, crosswalk="S")  # a default: harmless
    assert type(walker) is WalkerSpec and walker == WalkerSpec(route=route, speed=1.0)
    assert walker.route == route and isinstance(walker.speed, float) and walker.dataset == ""
    track = pedestrian_spec(track_t=[0, 1], track_xy=[[0, 0], [1, 0]], radius=0.4)
    assert type(track) is TrackReplaySpec and track.track_t == (0.0, 1.0) and track.radius == 0.4
    assert type(pedestrian_spec(dataset="dut")) is DatasetReplaySpec
    assert isinstance(walker, PedestrianSpec) and isinstance(track, PedestrianSpec)
    # the table's keys are exactly the kinds' fields, each declared with its checker
    kinds = (WalkerSpec, TrackReplaySpec, DatasetReplaySpec)
    assert PEDESTRIAN_KEYS == {f.name for kind in kinds for f in fields(kind)}
    assert all("check" in f.metadata for kind in kinds for f in fields(kind))
    # a key of another kind set to anything but its default would be ignored: an error
    with pytest.raises(ScenarioError, match=r"keys \['crosswalk'\] only apply to a dataset"):
        pedestrian_spec(route=route, crosswalk="N")
    with pytest.raises(ScenarioError, match=r"keys \['speed'\] apply to walkers"):
        pedestrian_spec(dataset="dut", speed=1.0)
    with pytest.raises(ScenarioError, match="unknown pedestrian keys"):
        pedestrian_spec(route=route, sped=1.0)
    with pytest.raises(ScenarioError, match="base of WalkerSpec"):
        PedestrianSpec()
    with pytest.raises(ScenarioError, match="walker needs exactly one of"):
        WalkerSpec(route=route, waypoints=((0.0, 0.0), (1.0, 0.0)))


def test_a_spec_as_a_complete_table_builds_it_again():
    from scenarios.spec import scenario_content, scenario_names

    specs = [p for name in scenario_names() for p in load_scenario(name).pedestrians]
    kinds = {type(p) for p in specs}
    assert kinds == {WalkerSpec, TrackReplaySpec, DatasetReplaySpec}  # the library has every kind
    for spec in specs:
        table = spec.table()
        assert set(table) == PEDESTRIAN_KEYS and pedestrian_spec(**table) == spec
    content = scenario_content(load_scenario("group_crossing"))
    assert content["pedestrians"] == [p.table() for p in load_scenario("group_crossing").pedestrians]
    assert content["ego"]["route"] == "straight"


def test_route_without_edge_is_rejected():
    spec = WalkerSpec(route=("S_w", "S_e"))
    with pytest.raises(ScenarioError, match="no walking strip from 'S_w' to 'S_e'"):
        spawn_pedestrians([spec], walk_graph(), np.random.default_rng(0), duration=1, dt=0.1)


# --------------------------------------------------------------------------- scenario files
def test_every_library_file_loads():
    from scenarios.spec import scenario_names

    for name in scenario_names():
        sc = load_scenario(name)
        assert sc.name == name and sc.description


@pytest.mark.parametrize(
    "data, match",
    [
        ({"schema": "x"}, "'schema' must be"),
        ({"schema": "pedmpc-scenario/1", "egoo": {}}, r"unknown keys \['egoo'\]"),
        ({"schema": "pedmpc-scenario/1", "ego": {"route": "u-turn"}}, "ego route must be one of"),
        ({"schema": "pedmpc-scenario/1", "ego": {"sped": 3}}, r"\[ego\]: unknown keys \['sped'\]"),
        (
            {"schema": "pedmpc-scenario/1", "pedestrians": [{"route": ["S_w", "Nowhere"]}]},
            "route node 'Nowhere' is not in map",
        ),
        ({"schema": "pedmpc-scenario/1", "simulation_frequency": 15}, "multiple of the 10 Hz"),
        ({"schema": "pedmpc-scenario/1", "expect": {"colision": False}}, "unknown keys"),
    ],
)
def test_bad_scenario_files(data, match):
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(data, default_name="bad")


def test_unknown_scenario_name_lists_library():
    with pytest.raises(ScenarioError, match="library scenarios are"):
        load_scenario("no_such_scenario")


def test_invalid_toml_is_reported(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("schema = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)


def test_env_config_timing():
    cfg = load_scenario("crossing_straight").to_env_config()
    assert cfg["policy_frequency"] == 10
    assert cfg["simulation_frequency"] % cfg["policy_frequency"] == 0


# --------------------------------------------------------------------------- env
def test_env_registered_and_pedestrians_collide():
    import gymnasium as gym

    from scenarios.env import ENV_ID, make_env, register_env

    assert register_env() == ENV_ID and ENV_ID in gym.registry
    # a pedestrian standing in the ego's lane 10 m ahead: driving on at 8 m/s must crash
    spec = TrackReplaySpec(track_t=(0.0, 30.0), track_xy=((2.0, -36.0), (2.0, -36.0)))
    sc = Scenario(pedestrians=(spec,))
    tr = spawn_pedestrians(sc.pedestrians, walk_graph(), np.random.default_rng(0), duration=5, dt=sc.sim_dt)
    env = make_env(sc.to_env_config())
    obs, _ = env.reset(seed=0, options={"pedestrians": tr})
    np.testing.assert_allclose(obs["ego"], [2.0, -46.0, math.pi / 2, 8.0], atol=1e-9)
    np.testing.assert_allclose(obs["pedestrians"][0, :3], [1.0, 2.0, -36.0], atol=1e-9)
    crashed = False
    for _ in range(30):
        obs, _, terminated, _, info = env.step(env.unwrapped.apply_control(0.0, 0.0))
        if info["crashed"]:
            crashed = True
            break
    env.close()
    assert crashed and terminated


def test_env_steering_sign_matches_planner_frame():
    from scenarios.env import make_env

    sc = Scenario()
    env = make_env(sc.to_env_config())
    env.reset(seed=0)
    for _ in range(10):  # positive steering turns left (counter-clockwise) in the y-up frame
        obs, *_ = env.step(env.unwrapped.apply_control(0.0, 0.2))
    env.close()
    assert obs["ego"][2] > math.pi / 2 + 0.1 and obs["ego"][0] < 2.0


def test_env_render_headless_draws_walkways():
    from scenarios.env import make_env

    env = make_env(Scenario().to_env_config(), render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    env.close()
    assert img.shape == (600, 600, 3) and img.std() > 10  # not an all-black frame


# --------------------------------------------------------------------------- predictors
@pytest.mark.parametrize("form", ["halfplane", "ellipse"])
def test_static_and_vehicle_predictions_obey_contract(form):
    k = float(mahalanobis_radius(0.99, form))  # the planner's ellipse scale
    p = StaticPredictor(0.1, radius=0.5, chance_form=form).predict(np.array([1.0, 2.0, 1.3, 0.0]), horizon=10)
    assert isinstance(p, Prediction) and p.means.shape == (1, 11, 4)
    np.testing.assert_allclose(k * np.sqrt(p.covs[0, -1, 0, 0]), 0.5, atol=1e-9)
    v = vehicle_prediction(np.array([0.0, 0.0, 0.0, 10.0]), horizon=10, chance_form=form)
    np.testing.assert_allclose(v.means[0, -1, :2], [10.0, 0.0])
    a, b = k * np.sqrt(np.diag(v.covs[0, 0, :2, :2]))
    assert (2.5 / a) ** 2 + (1.0 / b) ** 2 <= 1.0 + 1e-9  # the body corner is inside


def test_lqr_predictor_handles_off_map_pedestrian():
    pred = make_predictor("lqr", walk_graph())
    far = pred.predict(np.array([0.0, -30.0, 1.3, 0.0]), horizon=20)  # mid-road jaywalker
    assert far.n_branches == 1 and far.means[0, -1, 0] > 2.0
    with pytest.raises(ScenarioError, match="unknown predictor"):
        make_predictor("magic", walk_graph())


def test_oracle_returns_true_future():
    g = walk_graph()
    tr = spawn_pedestrians([CROSS], g, np.random.default_rng(0), duration=10, dt=0.05)
    oracle = make_predictor("oracle", g, tracks=tr)
    (p,) = oracle.predict_tracks([0], 2.0, horizon=10)
    np.testing.assert_allclose(p.means[0, -1, :2], tr.at(3.0)[0][0, :2], atol=1e-9)
    q = oracle.predict(tr.at(2.0)[0][0], horizon=10)
    np.testing.assert_allclose(q.means, p.means)


def test_clearance_of_rectangle():
    ego = np.array([0.0, 0.0, 0.0, 0.0])
    pts = np.array([[4.0, 0.0], [0.0, 3.0], [0.0, 0.0]])
    np.testing.assert_allclose(ego_clearance(ego, pts, np.full(3, 0.5)), [1.0, 1.5, -1.5])


def test_the_ego_body_is_highway_envs_car_and_one_rectangle_everywhere():
    from highway_env.vehicle.kinematics import Vehicle

    from planner import VehicleParams
    from scenarios.env import make_env
    from scenarios.geometry import EGO_VEHICLE, body_corners

    assert (Vehicle.LENGTH, Vehicle.WIDTH) == (EGO_VEHICLE.length, EGO_VEHICLE.width) == (5.0, 2.0)
    assert EGO_VEHICLE == VehicleParams() == default_planner().config.vehicle
    env = make_env(Scenario().to_env_config())
    env.reset(seed=0)
    car = env.unwrapped.vehicle
    assert (car.LENGTH, car.WIDTH) == (EGO_VEHICLE.length, EGO_VEHICLE.width)
    env.close()
    pose = np.array([3.0, -2.0, 0.7, 5.0])
    corners = body_corners(pose)
    assert corners.shape == (4, 2)
    sides = np.hypot(*np.diff(np.vstack([corners, corners[:1]]), axis=0).T)
    np.testing.assert_allclose(sides, [5.0, 2.0, 5.0, 2.0], atol=1e-12)  # boundary order
    np.testing.assert_allclose(ego_clearance(pose, corners, np.zeros(4)), 0.0, atol=1e-12)
    np.testing.assert_allclose(body_corners(np.stack([pose, pose]))[1], corners)


# --------------------------------------------------------------------------- closed loop
def test_episode_log_round_trip(tmp_path):
    ep = run_episode(load_scenario("crossing_straight"), "lqr", default_planner(), seed=0)
    path = ep.save(tmp_path / "ep.npz")
    back = load_episode(path)
    assert back.scenario == "crossing_straight" and back.predictor == "lqr"
    np.testing.assert_array_equal(back.ego, ep.ego)
    np.testing.assert_array_equal(back.pred_centers, ep.pred_centers)
    assert back.metrics == ep.metrics
    assert len(ep.status) == len(ep.controls) == ep.plans.shape[0]
    assert ep.pred_centers.shape[0] > 0  # predictions logged
    # solver statistics per step
    assert ep.iterations.shape == ep.n_dropped.shape == (len(ep.controls),)
    assert ep.iterations.min() >= 1
    np.testing.assert_array_equal(back.iterations, ep.iterations)
    np.testing.assert_array_equal(back.max_violation, ep.max_violation)


def test_episode_logs_the_time_of_each_phase():
    from scenarios.closed_loop import PHASES

    ep = run_episode(
        replace(load_scenario("crossing_straight"), duration=2.0),
        "lqr",
        default_planner(),
        seed=0,
        log_predictions=False,
    )
    for clock in ("wall_s", "cpu_s"):
        assert set(ep.timing[clock]) == set(PHASES)
        assert min(ep.timing[clock].values()) >= 0.0
    wall = ep.timing["wall_s"]
    assert wall["plan"] >= ep.solve_time.sum() and wall["simulate"] > 0 and wall["render"] == 0
    assert sum(wall.values()) == pytest.approx(ep.wall_time_s, rel=0.05)


def test_run_is_deterministic_for_a_seed():
    sc = load_scenario("crossing_straight")
    pl = default_planner()
    a = run_episode(sc, "lqr", pl, seed=7, log_predictions=False)
    b = run_episode(sc, "lqr", pl, seed=7, log_predictions=False)
    np.testing.assert_allclose(a.ego, b.ego)


def test_seed_gives_same_pedestrians_whatever_the_planner_horizon():
    sc = replace(load_scenario("several_pedestrians"), duration=1.0)
    a = run_episode(sc, "cv", default_planner(horizon=20), seed=1, log_predictions=False)
    b = run_episode(sc, "cv", default_planner(horizon=30), seed=1, log_predictions=False)
    np.testing.assert_array_equal(a.ped_states, b.ped_states)


def test_route_goal_lies_on_path():
    for route in ("straight", "left", "right"):
        sc = replace(Scenario(), ego=replace(Scenario().ego, route=route))
        path, goal_s = ego_route(sc)
        assert 0 < goal_s < path.length


def test_planner_exception_falls_back_to_braking():
    class Broken:
        def __init__(self):
            self._inner = default_planner()
            self.config = self._inner.config

        def reset(self):
            self._inner.reset()

        def solve(self, *args, **kwargs):
            raise RuntimeError("solver exploded")

    ep = run_episode(load_scenario("empty"), "lqr", Broken(), seed=0, log_predictions=False)
    m = ep.metrics
    assert m.fallback_count == m.n_steps > 0 and ep.status[0].startswith("planner error")
    assert ep.ego[-1, 3] < 0.1 and not m.collision  # braked to a stop


def test_random_traffic_spawns_highway_env_cars():
    sc = replace(load_scenario("empty"), duration=3.0, random_traffic=1.0)
    ep = run_episode(sc, "lqr", default_planner(), seed=0, log_predictions=False)
    assert ep.vehicles[-1, :, 0].sum() >= 1
    with pytest.raises(ScenarioError, match="random_traffic must be a probability"):
        replace(sc, random_traffic=2.0)


def test_failsafe_planner_drives_on_after_a_standstill():
    """Regression (found in the 200-seed sweep of 2026-12-14): on this seed the fail-safe
    planner stops mid-swerve before the zebra; once the pedestrian has crossed, the
    warm-started RTI iterate stayed at its standstill KKT point for the rest of the episode.
    The standstill restart (a cold solve, adopted when its plan is safe and moves on) must
    bring the car to its goal. The stuck iterate was found with the PIQP QP, which is kept here
    so the restart path stays exercised; the default HPIPM QP does not get stuck on this seed,
    and must reach the goal too."""
    scenario = load_scenario("crossing_straight")
    ep = run_episode(
        scenario,
        "lqr",
        default_planner(far_confidence=0.9, qp_solver="piqp"),
        seed=104,
        log_predictions=False,
    )
    assert any(s.startswith("fail-safe ok: standstill restart") for s in ep.status)
    assert ep.metrics.goal_reached and not ep.metrics.collision
    default = run_episode(
        scenario, "lqr", default_planner(far_confidence=0.9), seed=104, log_predictions=False
    )
    assert default.metrics.goal_reached and not default.metrics.collision
