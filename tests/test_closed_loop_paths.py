"""The closed loop's fast paths change no result: packed predictions handed to the planner
(no per-branch objects) and the env reused between the episodes of a process."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import scenarios.closed_loop as loop
import scenarios.env as pedenv
from planner import MPCPlanner
from planner.constraints import as_obstacle_tracks, step_confidences
from prediction import Prediction, PredictionArrays
from prediction.errors import InputError
from scenarios import default_planner, load_scenario, run_episode
from scenarios.closed_loop import StepPredictor, closed_loop_predictor, episode_tracks
from scenarios.episode import Episode
from scenarios.geometry import walk_graph
from scenarios.predictors import array_path, make_predictor, planner_takes_packed, vehicle_prediction


@pytest.fixture(scope="module")
def planner():
    return default_planner()


def assert_same_episode(a: Episode, b: Episode) -> None:
    """Every logged array (the planner's wall times aside), the statuses and the metrics."""
    for key in Episode._ARRAYS:
        if key != "solve_time":
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
            assert getattr(a, key).dtype == getattr(b, key).dtype, key
    assert a.status == b.status
    ma, mb = a.metrics.to_dict(), b.metrics.to_dict()
    for key in ("solve_ms_mean", "solve_ms_median", "solve_ms_p95", "solve_ms_max", "wall_time_s"):
        ma.pop(key), mb.pop(key)
    ma.pop("real_time_factor"), mb.pop("real_time_factor")
    assert ma == mb


def object_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make the closed loop predict through Prediction objects only (the path before packing)."""
    monkeypatch.setattr(loop, "array_path", lambda predictor: (None, ()))


def spy_obstacles(monkeypatch: pytest.MonkeyPatch) -> set[str]:
    """The kinds of pedestrian obstacles the planner is given from now on (filled as it runs):
    ``"PredictionArrays"``, ``"Prediction"`` (cars' predictions counted as ``"car"``)."""
    kinds: set[str] = set()
    real_plan = loop._plan

    def plan(ctx, rec, k, ego, obstacles, radii):
        for ob in obstacles:
            car = isinstance(ob, Prediction) and ob.branches[0].edges == ("vehicle",)
            kinds.add("car" if car else type(ob).__name__)
        return real_plan(ctx, rec, k, ego, obstacles, radii)

    monkeypatch.setattr(loop, "_plan", plan)
    return kinds


# --------------------------------------------------------------------------- packed predictions
@pytest.mark.parametrize(
    ("name", "seed"), [("several_pedestrians", 0), ("cross_traffic", 0), ("group_crossing", 3)]
)
def test_packed_predictions_give_the_object_path_episode(monkeypatch, planner, name, seed):
    scenario = dataclasses.replace(load_scenario(name), duration=8.0)
    kinds = spy_obstacles(monkeypatch)
    packed = run_episode(scenario, "lqr", planner, seed=seed)
    assert "PredictionArrays" in kinds and "Prediction" not in kinds - {"car"}  # packed only
    object_path(monkeypatch)
    kinds.clear()
    objects = run_episode(scenario, "lqr", planner, seed=seed)
    assert "PredictionArrays" not in kinds and "Prediction" in kinds
    assert packed.pred_centers.shape[0] > 0  # predictions were logged
    assert_same_episode(packed, objects)


def test_a_state_off_the_map_goes_through_the_fallback(monkeypatch, planner):
    scenario = dataclasses.replace(load_scenario("jaywalker"), duration=10.0)
    predictor = make_predictor("lqr", walk_graph())
    packed = run_episode(scenario, predictor, planner, seed=0)
    assert predictor.n_fallback > 0  # the constant-velocity fallback predicted some steps
    object_path(monkeypatch)
    assert_same_episode(packed, run_episode(scenario, "lqr", planner, seed=0))


def test_the_failsafe_planner_takes_packed_predictions(monkeypatch):
    scenario = dataclasses.replace(load_scenario("several_pedestrians"), duration=6.0)
    failsafe = default_planner(far_confidence=0.9)
    assert planner_takes_packed(failsafe)
    packed = run_episode(scenario, "lqr", failsafe, seed=1)
    object_path(monkeypatch)
    assert_same_episode(packed, run_episode(scenario, "lqr", failsafe, seed=1))


@pytest.mark.parametrize("name", ["lqr", "lqr-relinearised", "cv", "imm", "none", "oracle"])
def test_only_array_predictors_take_the_packed_path(name):
    tracks = episode_tracks(load_scenario("crossing_straight"), 0)
    predictor = closed_loop_predictor(name, tracks, 0.1, confidence=0.99, chance_form="halfplane")
    step = StepPredictor.of(predictor, 30, packed=True)
    path, catch = array_path(predictor)
    assert (step.packed is not None) == (path is not None) == name.startswith("lqr")
    assert StepPredictor.of(predictor, 30, packed=False).packed is None
    states = tracks.states[:, 40]
    preds = step(states, list(range(len(states))), 4.0)
    if name.startswith("lqr"):
        assert isinstance(preds, PredictionArrays) and catch
        assert preds.n_pedestrians == len(states)
    else:
        assert isinstance(preds, list) and len(preds) == len(states)


def test_a_planner_of_its_own_gets_prediction_objects():
    class Custom:
        config = MPCPlanner().config

    assert planner_takes_packed(MPCPlanner()) and not planner_takes_packed(Custom())


def _lqr_arrays(states):
    predictor = make_predictor("lqr", walk_graph()).primary
    packed = predictor.predict_batch_arrays(states, horizon=30)
    return packed, predictor.predict_many(states, horizon=30)


def test_planner_tracks_of_packed_predictions_are_the_objects_tracks():
    states = episode_tracks(load_scenario("several_pedestrians"), 1).states[:, 60]
    packed, objects = _lqr_arrays(states)
    assert packed.n_branches > len(states)  # some pedestrian has several branches
    car = vehicle_prediction(np.array([5.0, -20.0, 1.2, 6.0]), horizon=20, ts=0.2)
    conf = step_confidences(30, confidence=0.95)
    radii = [0.3, 0.25, 0.35, 0.2][: len(states)] + [0.0]
    kw = {"dt": 0.1, "n_steps": 30, "confidences": conf, "time_offset": 0.05, "radii": radii}
    for inflate in (None, 1.1):
        a = as_obstacle_tracks([packed, car], inflate=inflate, **kw)
        b = as_obstacle_tracks([*objects, car], inflate=inflate, **kw)
        for key in ("centers", "semi_axes", "angles", "radii"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
        np.testing.assert_array_equal(a.shape_params(1.1), b.shape_params(1.1))
    mixed = as_obstacle_tracks([objects[0], packed, car], **{**kw, "radii": [0.1, *radii]})
    np.testing.assert_array_equal(mixed.centers[1:], as_obstacle_tracks([packed, car], **kw).centers)


def test_packed_obstacle_errors_name_the_pedestrians(planner):
    states = episode_tracks(load_scenario("several_pedestrians"), 1).states[:, 60]
    packed, _ = _lqr_arrays(states)
    conf = step_confidences(30)
    with pytest.raises(InputError, match=f"sequence of {len(states)} radii"):
        as_obstacle_tracks(packed, dt=0.1, n_steps=30, confidences=conf, radii=[0.3])
    bad = dataclasses.replace(packed, means=packed.means.copy())
    bad.means[1, 5, 0] = np.nan
    path, _ = loop.ego_route(load_scenario("several_pedestrians"))
    result = planner.solve(np.array([0.0, -30.0, np.pi / 2, 6.0]), [bad], reference=path)
    assert result.used_fallback and "obstacles[0] branch 1 has non-finite" in result.status


# --------------------------------------------------------------------------- env reuse
def test_a_reused_env_gives_the_new_envs_episodes(monkeypatch, planner):
    monkeypatch.setattr(pedenv, "_IDLE_ENVS", [])
    made = []
    real_make_env = pedenv.make_env

    def counting_make_env(config, *, render_mode=None):
        made.append(config)
        return real_make_env(config, render_mode=render_mode)

    monkeypatch.setattr(pedenv, "make_env", counting_make_env)
    crossing = dataclasses.replace(load_scenario("crossing_straight"), duration=8.0)
    traffic = dataclasses.replace(load_scenario("cross_traffic"), duration=4.0, random_traffic=0.6)
    left = dataclasses.replace(load_scenario("left_turn_crosswalk"), duration=4.0)
    first = run_episode(crossing, "lqr", planner, seed=4)
    env = pedenv._IDLE_ENVS[-1]
    others = [run_episode(traffic, "cv", planner, seed=2), run_episode(left, "lqr", planner, seed=1)]
    again = run_episode(crossing, "lqr", planner, seed=4)
    assert len(made) == 1 and pedenv._IDLE_ENVS == [env]  # one env, reused three times
    assert_same_episode(first, again)
    assert others[0].vehicles[-1, :, 0].sum() > 0  # highway-env's random cars were spawned
    pedenv.clear_idle_envs()
    fresh = [run_episode(traffic, "cv", planner, seed=2), run_episode(left, "lqr", planner, seed=1)]
    for reused, new in zip(others, fresh, strict=True):
        assert_same_episode(reused, new)
    assert len(made) == 2  # after the clear, a new env (then reused for the second episode)


def test_an_episode_that_raises_does_not_give_its_env_back(monkeypatch):
    monkeypatch.setattr(pedenv, "_IDLE_ENVS", [])

    class Exploding:
        config = MPCPlanner().config

        def reset(self):
            pass

        def solve(self, *args, **kwargs):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_episode(load_scenario("empty"), "cv", Exploding(), seed=0, log_predictions=False)
    assert pedenv._IDLE_ENVS == []


def test_rendered_episodes_do_not_keep_their_env(monkeypatch, planner):
    monkeypatch.setattr(pedenv, "_IDLE_ENVS", [])
    frames = []
    scenario = dataclasses.replace(load_scenario("empty"), duration=1.0)
    run_episode(
        scenario, "cv", planner, seed=0, log_predictions=False, frame_callback=lambda e, k: frames.append(k)
    )
    assert frames and pedenv._IDLE_ENVS == []
