"""``pedmpc-intersection-v0`` as a gymnasium env: API check, registration, seeding, reward, spaces."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import scenarios.env as pedenv  # noqa: E402
from prediction.errors import ParameterError  # noqa: E402
from scenarios import default_planner, load_scenario, run_episode  # noqa: E402
from scenarios.env import ENV_ID, MAP_EXTENT, REWARD_WEIGHTS, PedestrianIntersectionEnv  # noqa: E402
from scenarios.pedestrians import PedestrianTracks  # noqa: E402

#: a pedestrian standing in the ego's lane 10 m ahead of its start (a scenario-file dict)
STANDING_IN_LANE = {
    "name": "standing",
    "duration": 10.0,
    "pedestrians": [{"track_t": [0.0, 30.0], "track_xy": [[2.0, -36.0], [2.0, -36.0]]}],
}


def make(scenario: object, **config: object) -> gym.Env:
    """``gymnasium.make`` by id with a scenario (and highway-env key overrides)."""
    return gym.make(ENV_ID, config={"scenario": scenario, **config})


def base(env: gym.Env) -> PedestrianIntersectionEnv:
    """The unwrapped pedestrian env."""
    inner = env.unwrapped
    assert isinstance(inner, PedestrianIntersectionEnv)
    return inner


def hold(env: gym.Env, a: float = 0.0, delta: float = 0.0) -> np.ndarray:
    """The normalised action of a world-frame ``[a, delta]`` [m/s^2, rad]."""
    return base(env).apply_control(a, delta).astype(np.float32)


def assert_same_tracks(a: PedestrianTracks, b: PedestrianTracks) -> None:
    for key in ("t", "states", "active", "radius"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.behaviours == b.behaviours and a.sources == b.sources


@pytest.fixture(scope="module")
def planner():
    return default_planner()


# --------------------------------------------------------------------------- API
def test_check_env_passes_without_warnings():
    env = make("crossing_straight")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # with its render checks (rgb_array and human, offscreen)
    env.close()
    # no warning is whitelisted: bounded spaces, seeded determinism and fresh infos hold
    assert [str(w.message) for w in caught] == []
    for box in env.observation_space.values():
        assert np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))


def test_make_by_id_in_a_fresh_interpreter():
    code = (
        "import sys\n"
        "import gymnasium as gym\n"
        "import scenarios\n"
        "assert 'highway_env' not in sys.modules and 'pygame' not in sys.modules\n"
        "env = gym.make('scenarios.env:pedmpc-intersection-v0',"
        " config={'scenario': 'crossing_straight'})\n"
        "obs, info = env.reset(seed=1)\n"
        "assert env.spec.id == 'pedmpc-intersection-v0' and info['episode_seed'] == 1\n"
        "assert env.unwrapped.tracks.n == 1 and obs['pedestrians'][0, 0] == 1.0\n"
        "env2 = gym.make('pedmpc-intersection-v0', config={'scenario': 'empty'})\n"
        "print('made', env2.unwrapped.scenario.name)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "SDL_VIDEODRIVER": "offscreen"},
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "made empty"


# --------------------------------------------------------------------------- seeding
def test_reset_seed_is_deterministic_and_seeds_differ():
    env, other = make("random_arrivals_straight"), make("random_arrivals_straight")
    obs_a, _ = env.reset(seed=5)
    tracks_a = env.unwrapped.tracks
    obs_b, _ = other.reset(seed=5)
    assert_same_tracks(tracks_a, other.unwrapped.tracks)
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    env.reset(seed=6)
    assert not np.array_equal(env.unwrapped.tracks.states, tracks_a.states)
    # seed=None continues the seeded generator: reproducible after the same seeded reset
    env.reset(seed=5)
    env.reset()
    drawn = env.unwrapped.tracks
    env.reset(seed=5)
    env.reset()
    assert_same_tracks(drawn, env.unwrapped.tracks)
    assert not np.array_equal(drawn.states, tracks_a.states)
    env.reset()  # the next unseeded episode is another one
    assert not np.array_equal(env.unwrapped.tracks.states, drawn.states)


class _Captured(Exception):
    """Raised by the env's reset inside run_episode once its arguments are recorded."""


@pytest.mark.parametrize(
    ("name", "seed"), [("random_arrivals_straight", 0), ("group_crossing", 3), ("late_starter", 11)]
)
def test_reset_spawns_the_tracks_run_episode_builds(monkeypatch, planner, name, seed):
    monkeypatch.setattr(pedenv, "_IDLE_ENVS", [])  # no env of an earlier episode: one is made
    captured = {}
    real_make_env = pedenv.make_env

    def recording_make_env(config, *, render_mode=None):
        env = real_make_env(config, render_mode=render_mode)

        def reset(*, seed=None, options=None):
            captured.update(seed=seed, tracks=options["pedestrians"], config=config)
            raise _Captured

        env.reset = reset
        return env

    monkeypatch.setattr(pedenv, "make_env", recording_make_env)
    with pytest.raises(_Captured):
        run_episode(load_scenario(name), "cv", planner, seed=seed)
    monkeypatch.undo()
    env = make(name)
    obs, info = env.reset(seed=seed)
    assert captured["seed"] == seed == info["episode_seed"]
    assert_same_tracks(env.unwrapped.tracks, captured["tracks"])
    states, active = captured["tracks"].at(0.0)
    np.testing.assert_array_equal(obs["pedestrians"][: len(active), 0], active.astype(float))
    np.testing.assert_array_equal(obs["pedestrians"][: len(active)][active, 1:3], states[active, :2])
    config = env.unwrapped.config
    for key, value in captured["config"].items():
        if key == "pedmpc":
            assert {k: config[key][k] for k in value} == value
        else:
            assert config[key] == value, key


def test_replaying_run_episode_controls_reproduces_its_states(planner):
    # with highway-env's random cars too: a car spawned after a step is seen at the next one
    scenario = dataclasses.replace(load_scenario("cross_traffic"), duration=2.0, random_traffic=0.6)
    episode = run_episode(scenario, "cv", planner, seed=2, log_predictions=False)
    assert episode.vehicles[-1, :, 0].sum() > episode.vehicles[0, :, 0].sum()
    env = make(scenario)
    obs, _ = env.reset(seed=2)
    for k, (a, delta) in enumerate(episode.controls):
        np.testing.assert_array_equal(obs["ego"], episode.ego[k])
        np.testing.assert_array_equal(obs["vehicles"], episode.vehicles[k])
        obs, *_ = env.step(base(env).apply_control(a, delta))
    np.testing.assert_array_equal(obs["ego"], episode.ego[-1])


def test_given_tracks_replace_the_seeded_ones():
    env = make("crossing_straight")
    env.reset(seed=0)
    given = dataclasses.replace(env.unwrapped.tracks, states=env.unwrapped.tracks.states + 1.0)
    _, info = env.reset(seed=0, options={"pedestrians": given})
    assert env.unwrapped.tracks is given and info["episode_seed"] is None
    with pytest.raises(TypeError, match="PedestrianTracks"):
        env.reset(options={"pedestrians": given.states})


@pytest.mark.parametrize(
    ("name", "config"),
    [
        ("cross_traffic", {"spawn_probability": 0.6}),  # IDM cars and highway-env's random ones
        ("several_pedestrians", {}),
    ],
)
def test_step_control_simulates_what_step_does(monkeypatch, name, config):
    """The planner's lean step with the lazily located ego lane gives the states, traffic and
    random draws of ``step`` with highway-env's own ego (its lane searched every frame)."""
    from highway_env.vehicle.kinematics import Vehicle

    env, lean = make(name, **config), make(name, **config)
    monkeypatch.setattr(pedenv, "EgoVehicle", Vehicle)
    obs, _ = env.reset(seed=3)
    monkeypatch.undo()
    assert type(base(env).vehicle) is Vehicle
    lean.reset(seed=3)
    rng = np.random.default_rng(0)
    n_cars = []
    for _ in range(60):
        a, delta = rng.uniform(-3.0, 2.0), rng.uniform(-0.3, 0.3)
        obs, *_ = env.step(base(env).apply_control(a, delta))
        ego, vehicles = base(lean).step_control(a, delta)
        np.testing.assert_array_equal(ego, obs["ego"])
        np.testing.assert_array_equal(vehicles, obs["vehicles"])
        np.testing.assert_array_equal(base(lean).observation_type.observe_pedestrians(), obs["pedestrians"])
        ego = base(lean).vehicle
        assert isinstance(ego, pedenv.EgoVehicle)
        eager = ego.road.network.get_closest_lane_index(ego.position, ego.heading)
        assert ego.lane_index == eager == base(env).vehicle.lane_index
        assert ego.lane is ego.road.network.get_lane(eager)
        n_cars.append(len(base(lean).road.vehicles))
    assert base(lean).steps == base(env).steps and base(lean).time == base(env).time
    assert base(lean).np_random.uniform() == base(env).np_random.uniform()
    if name == "cross_traffic":
        assert max(n_cars) > n_cars[0]  # random cars were spawned in both


# --------------------------------------------------------------------------- episode end
@pytest.mark.parametrize(
    ("scenario", "config", "steps"),
    [
        ("empty", {"duration": 1.0}, 10),
        ({"name": "short", "duration": 1.5}, {}, 15),
    ],
)
def test_truncated_when_the_duration_is_over(scenario, config, steps):
    env = make(scenario, **config)
    env.reset(seed=0)
    flags = [env.step(hold(env))[2:4] for _ in range(steps)]
    assert flags == [(False, False)] * (steps - 1) + [(False, True)]
    assert env.unwrapped.scenario.duration == steps / 10


def test_goal_reached_terminates_with_the_bonus():
    env = make("empty")
    env.reset(seed=0)
    for _ in range(200):
        _, reward, terminated, truncated, info = env.step(hold(env))
        if terminated or truncated:
            break
    assert terminated and not truncated and info["goal_reached"]
    assert info["route_s"] >= info["goal_s"] and info["rewards"]["goal"] == 1.0
    assert reward >= REWARD_WEIGHTS["goal"]


def test_collision_gives_the_penalty_and_terminates():
    env = make(STANDING_IN_LANE)
    env.reset(seed=0)
    for _ in range(30):
        _, reward, terminated, truncated, info = env.step(hold(env))
        if terminated:
            break
    assert terminated and not truncated and info["collision"] and info["rewards"]["collision"] == 1.0
    assert info["reward_components"]["collision"] == REWARD_WEIGHTS["collision"] < -50
    assert reward < REWARD_WEIGHTS["collision"] / 2


def test_leaving_the_map_terminates_with_a_clipped_observation():
    env = make("empty")
    env.reset(seed=0)
    env.unwrapped.vehicle.position = np.array([2.0, -(MAP_EXTENT + 20.0)])  # y-down frame
    obs, _, terminated, _, info = env.step(hold(env))
    assert terminated and info["off_map"] and obs in env.observation_space
    assert obs["ego"][1] == MAP_EXTENT


# --------------------------------------------------------------------------- reward terms
def test_reward_terms_have_the_expected_signs():
    env = make("empty")
    env.reset(seed=0)
    _, reward, *_, info = env.step(hold(env))  # 8 m/s at the 8 m/s reference: 0.8 m per step
    terms = info["rewards"]
    assert terms["progress"] == pytest.approx(1.0, abs=1e-3) and reward > 0.9
    assert terms["jerk"] == terms["steering_rate"] == 0.0
    _, reward, *_, info = env.step(hold(env, 3.0, 0.2))  # a sudden push and steer
    comp = info["reward_components"]
    assert info["rewards"]["jerk"] == pytest.approx(30.0, rel=0.02)  # 3 m/s^2 in 0.1 s
    assert info["rewards"]["steering_rate"] == pytest.approx(2.0, rel=1e-6)  # 0.2 rad in 0.1 s
    assert comp["jerk"] < 0 and comp["steering_rate"] < 0 and reward < comp["progress"]
    assert reward == pytest.approx(sum(comp.values()))


def test_standing_still_earns_no_progress():
    env = make("empty", pedmpc={"ego_speed": 0.0})
    env.reset(seed=0)
    _, reward, *_, info = env.step(hold(env))
    assert info["rewards"]["progress"] == 0.0 and reward == 0.0


def test_reward_weights_are_config_keys():
    env = make("empty", pedmpc={"reward": {"progress": 2.5}})
    env.reset(seed=0)
    _, reward, *_ = env.step(hold(env))
    assert env.unwrapped.config["pedmpc"]["reward"] == {**REWARD_WEIGHTS, "progress": 2.5}
    assert reward == pytest.approx(2.5, abs=3e-3)
    with pytest.raises(ParameterError, match="progres"):
        make("empty", pedmpc={"reward": {"progres": 1.0}})
    with pytest.raises(ParameterError, match="ego_sped"):
        make("empty", pedmpc={"ego_sped": 1.0})


# --------------------------------------------------------------------------- spaces
def test_headings_wrapped_for_gym_continuous_for_a_planner():
    """A left circle passes west: wrapped to [-pi, pi] by default, continuous via make_env."""
    wrapped = make("empty")
    planner_env = pedenv.make_env(load_scenario("empty").to_env_config())
    psi = {}
    for name, env in (("wrapped", wrapped), ("continuous", planner_env)):
        env.reset(seed=0)
        psi[name] = [env.step(hold(env, 0.0, 0.6))[0]["ego"][2] for _ in range(25)]
    assert max(psi["continuous"]) > math.pi + 0.3 and np.all(np.diff(psi["continuous"]) > 0)
    assert max(np.abs(psi["wrapped"])) <= math.pi and min(psi["wrapped"]) < 0
    np.testing.assert_allclose(np.cos(psi["wrapped"]), np.cos(psi["continuous"]), atol=1e-12)
    assert planner_env.observation_space["ego"].high[2] == math.inf


@pytest.mark.parametrize("name", ["cross_traffic", "several_pedestrians"])
def test_observations_stay_in_the_space_over_an_episode(name):
    env = make(name)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    for _ in range(env.unwrapped.max_steps):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert obs in env.observation_space and math.isfinite(reward)
        if terminated or truncated:
            break
