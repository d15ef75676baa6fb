"""Every library scenario as a closed-loop regression test on its outcome (LQR predictor).

Each scenario runs on two seeds with the default planner and must meet its file's
expectations: no collision, clearance, goal reached in time, no needless stop; crossing
scenarios also within 15 % of the yield reference (`scenarios.yield_reference`).
"""

from __future__ import annotations

import numpy as np
import pytest

from prediction.evaluation.datasets import data_root
from scenarios.closed_loop import check_expectations, default_planner, run_episode
from scenarios.spec import load_scenario, scenario_names
from scenarios.yield_reference import yield_reference

SEEDS = (0, 1)


@pytest.fixture(scope="module")
def planner():
    return default_planner()


def test_library_has_at_least_twelve_scenarios():
    names = scenario_names()
    assert len(names) >= 12
    for required in (
        "crossing_straight",
        "left_turn_crosswalk",
        "right_turn_crosswalk",
        "several_pedestrians",
        "group_crossing",
        "stop_on_crosswalk",
        "turn_back",
        "jaywalker",
        "late_starter",
        "cross_traffic",
        "empty",
    ):
        assert required in names


def _needs_data(scenario) -> bool:
    return any(p.dataset for p in scenario.pedestrians)


@pytest.mark.parametrize("name", scenario_names())
def test_scenario_meets_expectations(name, planner):
    scenario = load_scenario(name)
    root = data_root(required=False)
    if _needs_data(scenario) and (root is None or not (root / "dut").is_dir()):
        pytest.skip(f"{name} replays recorded tracks: DUT data (../shared/data/dut) not found")
    for seed in SEEDS:
        episode = run_episode(scenario, "lqr", planner, seed=seed, log_predictions=False)
        m = episode.metrics
        fails = check_expectations(m, scenario.expect)
        assert not fails, f"{name} seed {seed}: {fails}"
        assert not m.collision
        if "crossing" in scenario.tags:  # no needless waiting: close to the ideal yielding car
            bound = yield_reference(scenario, seed).time_to_goal
            assert m.time_to_goal <= 1.15 * bound, f"{name} seed {seed}: {m.time_to_goal} s"


def test_empty_intersection_never_brakes(planner):
    m = run_episode(load_scenario("empty"), "lqr", planner, seed=3).metrics
    assert m.goal_reached and m.max_decel < 0.5 and m.min_speed > 7.5
    assert m.fallback_count == 0


@pytest.mark.parametrize("predictor", ["lqr-relinearised", "cv", "imm", "oracle"])
def test_other_predictors_keep_clear_in_the_default_scenario(predictor, planner):
    m = run_episode(
        load_scenario("crossing_straight"), predictor, planner, seed=0, log_predictions=False
    ).metrics
    assert m.n_steps > 0 and np.isfinite(m.min_clearance)
    # every predictor that looks ahead keeps the car clear here
    assert not m.collision and m.goal_reached and m.min_clearance > 0.0


def test_without_prediction_the_car_does_not_yield(planner):
    """The ``none`` predictor (a static disc at the observed position) does not see the crossing
    coming: the car drives past the pedestrian at its reference speed, as on the empty
    intersection, where the LQR prediction makes it slow down and let the pedestrian cross."""
    scenario = load_scenario("crossing_straight")
    ref_speed = scenario.ego.ref_speed
    free = run_episode(load_scenario("empty"), "none", planner, seed=0, log_predictions=False).metrics
    blind = run_episode(scenario, "none", planner, seed=0, log_predictions=False).metrics
    lqr = run_episode(scenario, "lqr", planner, seed=0, log_predictions=False).metrics
    assert blind.goal_reached and blind.fallback_count == 0
    assert blind.min_speed > 0.95 * ref_speed and blind.max_decel < 0.5  # never brakes
    assert blind.time_to_goal == pytest.approx(free.time_to_goal, abs=0.15)
    assert lqr.min_speed < 0.5 * ref_speed and lqr.time_to_goal > blind.time_to_goal + 2.0


def test_rl_baseline_plugs_into_the_closed_loop(planner):
    """The paper's RL baseline (here on a coarse 0.5 m grid with three goals, to stay fast)
    drives the default scenario through the same contract."""
    from prediction.baselines.grid import GridParams
    from prediction.baselines.rl import RLPredictor, arm_end_goals
    from scenarios.geometry import walk_graph

    graph = walk_graph()
    goals = {k: v for k, v in arm_end_goals(graph).items() if k in ("S_e", "S_w", "E_s")}
    rl = RLPredictor(
        graph, goals=goals, ts=0.1, grid_params=GridParams(resolution=0.5), cache_dir=None, name="rl"
    )
    ep = run_episode(load_scenario("crossing_straight"), rl, planner, seed=0, log_predictions=False)
    m = ep.metrics
    assert ep.predictor == "rl" and not m.collision and m.goal_reached and m.min_clearance > 0.3


def test_rl_by_name_is_built_once_per_process(monkeypatch):
    import prediction.baselines.rl as rl_module
    from prediction.registry import rl_baseline
    from scenarios.geometry import walk_graph
    from scenarios.predictors import make_predictor

    built = []

    class FakeRL:
        def __init__(self, graph, *, ts, name):
            built.append((graph, ts, name))

    monkeypatch.setattr(rl_module, "RLPredictor", FakeRL)
    rl_baseline.cache_clear()
    try:
        a = make_predictor("rl", walk_graph(), ts=0.1)
        b = make_predictor("rl", walk_graph(), ts=0.1)
        assert a.primary is b.primary and built == [(walk_graph(), 0.1, "rl")]
        assert a.name == b.name == "rl"  # each episode its own constant-velocity fallback
    finally:
        rl_baseline.cache_clear()
