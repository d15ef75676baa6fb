"""The planning-based RL baseline (paper's ref. [17]): grid, value iteration, sampling, goal filter."""

from __future__ import annotations

import numpy as np
import pytest

from prediction import InputError, MapError, ParameterError, Predictor, paper_intersection
from prediction.baselines.grid import CROSSWALK, ROAD, SIDEWALK, GridParams, rasterise
from prediction.baselines.rl import RLParams, RLPredictor, arm_end_goals
from prediction.baselines.value_iteration import (
    ValueIterationParams,
    bellman_residual,
    clear_cache,
    greedy_rollout,
    value_iteration,
)
from tests.conftest import GOAL_PAPER, X0_PAPER

COARSE = GridParams(resolution=0.4)


@pytest.fixture(scope="module")
def graph():
    return paper_intersection()


@pytest.fixture(scope="module")
def grid(graph):
    return rasterise(graph)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("rl_cache")


@pytest.fixture(scope="module")
def rl_all_goals(graph, cache):
    """Every arm end as a goal, on a 0.4 m grid (fast)."""
    return RLPredictor(graph, grid_params=COARSE, cache_dir=cache)


# ---------------------------------------------------------------------------- grid
def test_grid_labels_and_rewards(grid):
    def at(x, y):
        return int(grid.label_at(np.array([x, y])))

    assert at(-3.5, -10.0) == SIDEWALK
    assert at(-3.5, -3.5) == SIDEWALK  # corner square: sidewalk wins over crosswalk
    assert at(0.0, -3.5) == CROSSWALK
    assert at(0.0, 0.0) == ROAD
    assert at(-10.0, -10.0) == ROAD
    i, j = grid.cell_index(np.array([0.0, -3.5]))
    assert grid.rewards[i, j] == -1.0
    i, j = grid.cell_index(np.array([0.0, 0.0]))
    assert grid.rewards[i, j] == -3.0
    # 4 crossings of 5 m x 2 m at 0.2 m cells
    assert int((grid.labels == CROSSWALK).sum()) == 4 * 25 * 10
    assert grid.resolution == 0.2


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("reward_road", 1.0, "reward_road must be finite and < 0"),
        ("reward_sidewalk", 0.0, "reward_sidewalk must be finite and < 0"),
        ("reward_goal", 0.5, "reward_goal must be finite and <= 0"),
        ("resolution", -0.2, "resolution must be finite and > 0"),
    ],
)
def test_grid_params_validated(field, value, match):
    with pytest.raises(ParameterError, match=match):
        GridParams(**{field: value})


# ---------------------------------------------------------------------------- value iteration
@pytest.mark.parametrize("goal", [tuple(GOAL_PAPER), (-3.5, 20.0)])
def test_value_iteration_converges_and_greedy_policy_reaches_goal(grid, goal):
    params = ValueIterationParams()
    vf = value_iteration(grid, goal, params)
    assert vf.converged
    assert vf.residual < params.tol
    assert bellman_residual(grid, vf, params) < params.tol
    X, Y = grid.cell_centres()
    sw = grid.labels == SIDEWALK
    starts = np.stack([X[sw], Y[sw]], axis=1)
    reached, steps = greedy_rollout(grid, vf, starts, params)
    assert reached.all(), f"{(~reached).sum()} sidewalk cells do not reach the goal"
    # values increase towards the goal
    i0, j0 = grid.cell_index(X0_PAPER[:2])
    ig, jg = grid.cell_index(np.asarray(goal))
    assert vf.V[i0, j0] < vf.V[ig, jg] == 0.0


def test_unconverged_value_iteration_is_flagged(grid):
    vf = value_iteration(grid, tuple(GOAL_PAPER), ValueIterationParams(max_iter=5))
    assert not vf.converged
    assert vf.residual > 1e-2


def test_nearest_transitions_converge(grid):
    params = ValueIterationParams(transitions="nearest")
    vf = value_iteration(grid, tuple(GOAL_PAPER), params)
    assert vf.converged and bellman_residual(grid, vf, params) < params.tol


def test_value_cache_roundtrip_and_invalidation(tmp_path):
    grid = rasterise(paper_intersection(), COARSE)
    first = value_iteration(grid, (10.0, 3.5), cache_dir=tmp_path)
    files = sorted(tmp_path.glob("vi-*.npz"))
    assert len(files) == 1 and not first.from_cache
    again = value_iteration(grid, (10.0, 3.5), cache_dir=tmp_path)
    assert again.from_cache
    np.testing.assert_array_equal(again.V, first.V)
    # other parameters -> another key
    value_iteration(grid, (10.0, 3.5), ValueIterationParams(discount=0.95), cache_dir=tmp_path)
    assert len(list(tmp_path.glob("vi-*.npz"))) == 2
    assert clear_cache(tmp_path) == 2
    assert not list(tmp_path.glob("vi-*.npz"))
    # no cache dir: nothing written anywhere under tmp_path
    value_iteration(grid, (10.0, 3.5), cache_dir=None)
    assert not list(tmp_path.iterdir())


def test_goal_off_the_grid_is_rejected(graph, grid):
    with pytest.raises(MapError, match=r"goal .*outside the grid of map 'paper_intersection'"):
        value_iteration(grid, (100.0, 0.0))
    with pytest.raises(MapError, match=r"goal 'far' \(50.00, 50.00\) is outside the grid"):
        RLPredictor(graph, goals={"far": (50.0, 50.0)}, grid_params=COARSE, cache_dir=None)


def test_vi_params_validated():
    with pytest.raises(ParameterError, match="discount must lie strictly between 0 and 1"):
        ValueIterationParams(discount=1.0)
    with pytest.raises(ParameterError, match="transitions must be 'bilinear' or 'nearest'"):
        ValueIterationParams(transitions="cubic")


# ---------------------------------------------------------------------------- prediction
def test_default_goals_are_arm_ends(graph, rl_all_goals):
    goals = arm_end_goals(graph)
    assert sorted(goals) == ["E_n", "E_s", "N_e", "N_w", "S_e", "S_w", "W_n", "W_s"]
    assert rl_all_goals.goal_names == tuple(goals)
    assert isinstance(rl_all_goals, Predictor)


def test_sampled_means_move_toward_the_goal(graph, cache):
    rl = RLPredictor(graph, goals={"g": tuple(GOAL_PAPER)}, cache_dir=cache)
    pred = rl.predict(X0_PAPER, horizon=200)
    assert pred.n_branches == 1
    b = pred.branches[0]
    assert b.edges == ("g",) and b.weight == pytest.approx(1.0)
    assert b.samples.shape == (100, 201, 2)
    d = np.hypot(*(b.means[:, :2] - GOAL_PAPER).T)
    assert d[0] > 19.0 and d[-1] < 1.0
    assert np.all(np.diff(d[::10]) < 0.05)  # every second closer (or already there)
    # the samples stop in the goal region
    assert np.all(np.hypot(*(b.samples[:, -1] - GOAL_PAPER).T) < 1.0)
    assert np.all(np.linalg.eigvalsh(b.covs) > 0)  # floor makes covariances PD
    np.testing.assert_array_equal(b.means[0], X0_PAPER)


def test_prediction_is_deterministic_and_seeded(graph, cache):
    rl = RLPredictor(
        graph,
        goals={"g": tuple(GOAL_PAPER)},
        grid_params=COARSE,
        params=RLParams(alpha=20.0, n_samples=30),
        cache_dir=cache,
        seed=3,
    )
    a = rl.predict(X0_PAPER, horizon=40)
    b = rl.predict(X0_PAPER, horizon=40)
    np.testing.assert_array_equal(a.branches[0].samples, b.branches[0].samples)
    c = rl.predict(X0_PAPER, horizon=40, rng=np.random.default_rng(99))
    assert not np.array_equal(a.branches[0].samples, c.branches[0].samples)
    # an initial covariance spreads the samples at step 0
    d = rl.predict(X0_PAPER, horizon=5, cov0=np.diag([0.1, 0.1, 0.01, 0.01]))
    assert d.branches[0].covs[0, 0, 0] > 0.02


def test_all_goal_prediction_weights(rl_all_goals):
    pred = rl_all_goals.predict(X0_PAPER, horizon=50)
    assert pred.n_branches == 8
    assert pred.weights.sum() == pytest.approx(1.0)
    w = dict(zip([b.edges[0] for b in pred.branches], pred.weights, strict=True))
    assert w["S_w"] < 0.01  # behind a pedestrian heading north
    for b in pred.branches:
        assert b.means.shape == (51, 4) and b.covs.shape == (51, 4, 4)


def _walk(points, speed=1.3, ts=0.1):
    """Positions every ``ts`` along a polyline at ``speed``."""
    pts = np.asarray(points, float)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.arange(0.0, seg.sum(), speed * ts)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=1)


def test_goal_posterior_concentrates_on_the_true_goal(rl_all_goals):
    # north along the west sidewalks to the end of the north arm (goal N_w at (-3.5, 20))
    track = _walk([(-3.5, -10.0), (-3.5, 12.0)])
    state = np.array([*track[-1], 1.3, np.pi / 2])
    post = rl_all_goals.goal_posterior(state, track[:-1])
    assert max(post, key=post.get) == "N_w"
    assert post["N_w"] > 0.9
    # posterior of the true goal grows as the walk goes on
    p_true = [
        rl_all_goals.goal_posterior(np.array([*track[k], 1.3, np.pi / 2]), track[:k])["N_w"]
        for k in (5, 20, 60)
    ]
    assert p_true[0] < p_true[1] < p_true[2]
    # and the prediction's branch weights are that posterior
    pred = rl_all_goals.predict(state, horizon=10, history=track[:-1])
    assert pred.most_likely().edges == ("N_w",)


def test_goal_posterior_for_a_turning_walk(rl_all_goals):
    # north, then east along the south crossing and south along the east arm: goal S_e
    track = _walk([(-3.5, -10.0), (-3.5, -3.5), (3.5, -3.5), (3.5, -12.0)])
    state = np.array([*track[-1], 1.3, -np.pi / 2])
    post = rl_all_goals.goal_posterior(state, track[:-1])
    assert max(post, key=post.get) == "S_e" and post["S_e"] > 0.9


def test_goal_switching_keeps_posterior_soft(graph, cache, rl_all_goals):
    rl = RLPredictor(graph, grid_params=COARSE, cache_dir=cache, params=RLParams(goal_switch_prob=0.05))
    track = _walk([(-3.5, -10.0), (-3.5, 12.0)])
    state = np.array([*track[-1], 1.3, np.pi / 2])
    post = rl.goal_posterior(state, track[:-1])
    assert 0.3 < post["N_w"] < 0.999
    assert min(post.values()) > 1e-6
    hard = rl_all_goals.goal_posterior(state, track[:-1])
    assert min(hard.values()) < 1e-20


# ---------------------------------------------------------------------------- bad input
def test_nan_history_is_rejected(rl_all_goals):
    h = _walk([(-3.5, -10.0), (-3.5, -5.0)])
    h[3, 1] = np.nan
    with pytest.raises(InputError, match="history contains non-finite values"):
        rl_all_goals.predict(X0_PAPER, horizon=10, history=h)


def test_empty_history_is_rejected(rl_all_goals):
    with pytest.raises(InputError, match="history is empty"):
        rl_all_goals.predict(X0_PAPER, horizon=10, history=np.empty((0, 2)))


@pytest.mark.parametrize("shape", [(5,), (5, 3), (2, 5, 2)])
def test_history_shape_is_checked(rl_all_goals, shape):
    with pytest.raises(InputError, match=r"history must have shape \(T, 2\) or \(T, 4\)"):
        rl_all_goals.goal_posterior(X0_PAPER, np.zeros(shape))


def test_off_grid_state_and_history(rl_all_goals):
    with pytest.raises(MapError, match=r"state \(90.00, 0.00\) is outside the grid"):
        rl_all_goals.predict(np.array([90.0, 0.0, 1.0, 0.0]), horizon=10)
    h = np.array([[-3.5, -12.0], [-3.5, -90.0]])
    with pytest.raises(MapError, match=r"history\[1\] .* is outside the grid"):
        rl_all_goals.predict(X0_PAPER, horizon=10, history=h)


def test_bad_horizon_state_and_params(rl_all_goals):
    with pytest.raises(InputError, match="horizon must be a positive integer"):
        rl_all_goals.predict(X0_PAPER, horizon=0)
    with pytest.raises(InputError, match="state contains non-finite"):
        rl_all_goals.predict(np.array([np.nan, 0.0, 1.0, 0.0]), horizon=10)
    with pytest.raises(ParameterError, match="n_samples must be an integer >= 2"):
        RLParams(n_samples=1)
    with pytest.raises(ParameterError, match="alpha must be finite and > 0"):
        RLParams(alpha=-1.0)
    with pytest.raises(InputError, match="unknown goal 'nowhere'"):
        rl_all_goals.policy("nowhere", np.zeros((1, 2)))


def test_history_with_four_columns_equals_positions(rl_all_goals):
    track = _walk([(-3.5, -10.0), (-3.5, -4.0)])
    state = np.array([*track[-1], 1.3, np.pi / 2])
    full = np.column_stack([track[:-1], np.full(len(track) - 1, 1.3), np.full(len(track) - 1, np.pi / 2)])
    assert rl_all_goals.goal_posterior(state, full) == rl_all_goals.goal_posterior(state, track[:-1])


# ---------------------------------------------------------------------------- CLI
def test_compare_command_writes_both_figures(tmp_path):
    from scenarios.cli import main

    rc = main(
        [
            "compare",
            "--out",
            str(tmp_path),
            "--no-cache",
            "--samples",
            "20",
            "--horizon",
            "60",
            "--horizon-fig5",
            "40",
        ]
    )
    assert rc == 0
    for name in ("fig4_rl_vs_lqr.png", "fig5_symmetric_goal.png"):
        f = tmp_path / name
        assert f.is_file() and f.stat().st_size > 20_000


def test_ts_keyword_overrides_params(graph, cache):
    rl = RLPredictor(graph, goals={"g": tuple(GOAL_PAPER)}, grid_params=COARSE, ts=0.4, cache_dir=cache)
    assert rl.ts == 0.4 and rl.params.ts == 0.4
    pred = rl.predict(X0_PAPER, horizon=12)
    assert pred.ts == 0.4
    # 12 steps of 0.4 s at ~1.3 m/s: about 5 m travelled
    assert 4.0 < np.hypot(*(pred.branches[0].means[-1, :2] - X0_PAPER[:2])) < 6.5
    with pytest.raises(ParameterError, match="ts must be finite and > 0"):
        RLPredictor(graph, goals={"g": tuple(GOAL_PAPER)}, grid_params=COARSE, ts=-1.0, cache_dir=cache)
