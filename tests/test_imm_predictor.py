"""The multi-mode IMM predictor: modes, online weights, floor, snap limit, tracker."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prediction.baselines.constant_velocity import ConstantVelocityPredictor
from prediction.errors import InputError, ParameterError
from prediction.graph import Edge, Node, WalkGraph
from prediction.imm import IMMParams, IMMPredictor, startup_schedule


def plus_graph(width: float = 2.0) -> WalkGraph:
    """Two straight 40 m corridors crossing at the origin, both directions."""
    nodes = [Node("C", 0, 0), Node("N", 0, 20), Node("S", 0, -20), Node("E", 20, 0), Node("W", -20, 0)]
    edges = []
    for arm in "NSEW":
        edges += [Edge(f"C->{arm}", "C", arm, width), Edge(f"{arm}->C", arm, "C", width)]
    return WalkGraph(nodes, edges, name="plus")


@pytest.fixture(scope="module")
def graph() -> WalkGraph:
    return plus_graph()


def straight_history(start, velocity, n: int, ts: float = 0.1) -> np.ndarray:
    """``n`` positions at ``ts`` ending at ``start + (n-1) ts velocity``."""
    return np.asarray(start, float) + ts * np.arange(n)[:, None] * np.asarray(velocity, float)


def state_of(history: np.ndarray, ts: float = 0.1, window: int = 4) -> np.ndarray:
    d = (history[-1] - history[-1 - window]) / (window * ts)
    return np.array([*history[-1], np.hypot(*d), math.atan2(d[1], d[0])])


def graph_share(pred, edge: str) -> float:
    """Share of the graph-mode weight on branches that take ``edge``."""
    g = [b for b in pred.branches if b.mode == "graph"]
    tot = sum(b.weight for b in g)
    return sum(b.weight for b in g if edge in b.edges) / tot


def test_standing_pedestrian_stays_while_startups_grow_at_the_rate(graph):
    params = IMMParams(startup_rate=0.2, startup_bin=2.0, startup_bins=3, weight_floor=1e-6)
    pred_ = IMMPredictor(graph, params)
    rng = np.random.default_rng(0)
    hist = np.array([0.5, -6.0]) + rng.normal(0, 0.01, (21, 2))
    pred = pred_.predict(state_of(hist), horizon=80, history=hist)
    stand = [b for b in pred.branches if b.mode == "stand"]
    starts = [b for b in pred.branches if b.mode == "start"]
    assert len(stand) == 1 and starts
    np.testing.assert_allclose(stand[0].means[:, :2], np.repeat(hist[-1:], 81, axis=0))
    # the standing mode dominates for a pedestrian that did not move
    w_stand_mode = stand[0].weight + sum(b.weight for b in starts)
    assert w_stand_mode > 0.9
    onset, prob, stay = startup_schedule(params, 80)
    np.testing.assert_array_equal(onset, [15, 35, 55])  # bin middles + the 0.5 s lag
    for k_on, p in zip(onset, prob, strict=True):
        w = sum(b.weight for b in starts if _onset(b) == k_on)
        assert w / w_stand_mode == pytest.approx(p, rel=1e-3)
    # cumulative start-up probability by the end of the bins: 1 - exp(-rate * 6 s)
    assert sum(b.weight for b in starts) / w_stand_mode == pytest.approx(1 - math.exp(-0.2 * 6.0), rel=1e-3)
    # a start-up branch waits, then walks
    b = starts[0]
    k = _onset(b)
    np.testing.assert_allclose(b.means[: k + 1, :2], np.repeat(hist[-1:], k + 1, axis=0))
    assert np.hypot(*(b.means[-1, :2] - hist[-1])) > 1.0


def _onset(branch) -> int:
    moved = np.flatnonzero(np.hypot(*(branch.means[:, :2] - branch.means[0, :2]).T) > 1e-12)
    return int(moved[0]) - 1


def test_free_mode_reproduces_constant_velocity(graph):
    params = IMMParams()
    state = np.array([7.0, 9.0, 1.4, 0.7])  # far from every strip: free and standing only
    pred = IMMPredictor(graph, params).predict(state, horizon=40)
    free = next(b for b in pred.branches if b.mode == "free")
    # its acceleration noise grows with the speed above the map's: (1.4 / 1.25)^2
    q = params.free_accel_noise * (1.4 / params.map_speed) ** params.noise_speed_exponent
    cv = ConstantVelocityPredictor(0.1, q, initial_cov=params.free_initial_cov).predict(state, horizon=40)
    np.testing.assert_allclose(free.means, cv.branches[0].means, atol=1e-12)
    np.testing.assert_allclose(free.covs, cv.branches[0].covs, atol=1e-12)


def test_beyond_the_snap_limit_only_free_and_standing_remain(graph):
    pred_ = IMMPredictor(graph, IMMParams(snap_limit=1.5))
    far = pred_.predict([5.0, 5.0, 1.3, 0.0], horizon=30)
    assert {b.mode for b in far.branches} <= {"free", "stand"}
    assert "free" in {b.mode for b in far.branches}
    near = pred_.predict([2.0, 5.0, 1.3, math.pi / 2], horizon=30)  # 1 m off the N strip
    assert "graph" in {b.mode for b in near.branches}


def test_straight_walker_through_a_junction_moves_weight_to_straight(graph):
    pred_ = IMMPredictor(graph, IMMParams())
    # walked north from y = -4 and is 1 s past the centre of the junction
    hist = straight_history([0.3, -4.0], [0.0, 1.3], 41)
    share = graph_share(pred_.predict(state_of(hist), horizon=30, history=hist), "C->N")
    assert share > 0.9


def test_turning_walker_moves_weight_to_the_turn(graph):
    pred_ = IMMPredictor(graph, IMMParams())
    north = straight_history([0.0, -3.0], [0.0, 1.3], 24)
    east = straight_history(north[-1], [1.3, 0.0], 11)[1:]  # turned east 1 s ago
    hist = np.vstack([north, east])
    share = graph_share(pred_.predict(state_of(hist), horizon=30, history=hist), "C->E")
    assert share > 0.8
    # before the turn the same walker's weight was not on the turn
    before = graph_share(pred_.predict(state_of(north), horizon=30, history=north), "C->E")
    assert before < 0.5


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-25, 25),
    y=st.floats(-25, 25),
    v=st.floats(0, 2.5),
    th=st.floats(-math.pi, math.pi),
    n=st.integers(0, 25),
    nan_at=st.integers(-1, 24),
)
def test_weights_sum_to_one_and_respect_the_floor(x, y, v, th, n, nan_at):
    graph = plus_graph()
    params = IMMParams(weight_floor=0.002)
    hist = straight_history([x, y], [v * math.cos(th), v * math.sin(th)], n)
    hist = hist - hist[-1] + [x, y] if n else hist
    if 0 <= nan_at < n:
        hist[nan_at] = np.nan
    pred = IMMPredictor(graph, params).predict([x, y, v, th], horizon=30, history=hist if n else None)
    w = pred.weights
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    assert w.min() >= min(params.weight_floor, 0.5 / len(w)) - 1e-15
    assert len(w) <= params.max_branches
    for b in pred.branches:
        assert np.all(np.isfinite(b.means)) and np.all(np.isfinite(b.covs))


def test_short_gappy_or_missing_history_is_defined(graph):
    pred_ = IMMPredictor(graph)
    s = [0.2, -5.0, 1.2, math.pi / 2]
    none = pred_.predict(s, horizon=20)
    nan = pred_.predict(s, horizon=20, history=np.full((10, 2), np.nan))
    short = pred_.predict(s, horizon=20, history=[[0.2, -5.0]])
    for p in (nan, short):  # no velocity in the history: the state's velocity alone
        np.testing.assert_allclose(p.weights, none.weights)
    with pytest.raises(InputError, match=r"history\[0\]"):
        pred_.predict(s, horizon=20, history=np.zeros((5, 3)))


def test_tracker_and_stateless_call_agree(graph):
    pred_ = IMMPredictor(graph)
    north = straight_history([0.4, -6.0], [0.0, 1.2], 50)
    east = straight_history(north[-1], [1.25, 0.05], 20)[1:]
    xy = np.vstack([north, east])
    xy[30] = np.nan  # a missing sample
    tr = pred_.tracker()
    for k in range(len(xy)):
        tr.update(xy[k])
        if k in (3, 35, 60):
            state = tr.current_state()
            a = tr.predict(40)
            b = pred_.predict(state, horizon=40, history=xy[: k + 1])
            assert a.n_branches == b.n_branches
            for ba, bb in zip(a.branches, b.branches, strict=True):
                assert ba.edges == bb.edges and ba.mode == bb.mode
                assert ba.weight == pytest.approx(bb.weight, abs=1e-12)
                np.testing.assert_allclose(ba.means, bb.means, atol=1e-12)


def test_tracker_time_gaps(graph):
    tr = IMMPredictor(graph).tracker()
    assert tr.predict(10) is None
    for k in range(10):
        tr.update([0.0, -5 + 0.13 * k], t=0.1 * k)
    n = tr.n_updates
    tr.update([0.0, -5 + 0.13 * 12], t=1.2)  # two samples missed: filled as missing
    assert tr.n_updates == n + 1  # the 0.4 s window from t = 0.8 s is complete
    assert tr.current_state()[2] == pytest.approx(1.3)  # so the gap kept the time base
    tr.update([0.0, -5 + 0.13 * 13], t=1.3)  # window from t = 0.9 s: complete
    tr.update([0.0, -5 + 0.13 * 14], t=1.4)  # window from t = 1.0 s: missing sample
    assert tr.n_updates == n + 2
    tr.update([0.0, 3.0], t=10.0)  # a long gap restarts the filter
    assert tr.n_updates == 0 and tr.predict(10) is not None


def test_turn_priors_split_the_weight(graph):
    priors = {"S->C": {"C->N": 0.7, "C->E": 0.2, "C->W": 0.1}}
    pred_ = IMMPredictor(graph, IMMParams(weight_floor=1e-6), turn_priors=priors)
    hist = straight_history([0.0, -5.0], [0.0, 1.3], 11)
    pred = pred_.predict(state_of(hist), horizon=60, history=hist)
    shares = {e: graph_share(pred, e) for e in ("C->N", "C->E", "C->W")}
    assert shares["C->N"] / shares["C->E"] == pytest.approx(3.5, rel=1e-4)  # floor: 1e-6
    with pytest.raises(ParameterError, match="not its successors"):
        IMMPredictor(graph, turn_priors={"S->C": {"C->S": 1.0}})


def test_params_validation_and_round_trip():
    p = IMMParams(prior_free=0.3, startup_rate=0.25)
    assert IMMParams.from_dict(p.to_dict()).to_dict() == p.to_dict()
    with pytest.raises(ParameterError, match="prior_stand"):
        IMMParams(prior_stand=0.6, prior_free=0.5)
    with pytest.raises(ParameterError, match="unknown IMM parameter"):
        IMMParams.from_dict({"prior_fre": 0.2})
    with pytest.raises(ParameterError, match="lateral_keep"):
        IMMParams(lateral_keep=1.5)


@pytest.mark.skipif(
    not __import__("prediction._kernel", fromlist=["HAVE_NUMBA"]).HAVE_NUMBA,
    reason="numba not installed (pedmpc[fast])",
)
def test_compiled_filter_equals_numpy(graph):
    from prediction.imm import ModeEvidence

    rng = np.random.default_rng(5)
    params = IMMParams()
    hists, states = [], []
    for i in range(30):
        n = int(rng.integers(0, 30))
        v = rng.uniform(0, 2) * np.array([math.cos(i), math.sin(i)])
        h = straight_history(rng.uniform(-6, 6, 2), v, n) + rng.normal(0, 0.03, (n, 2))
        if n > 5:
            h[rng.integers(0, n)] = np.nan
        hists.append(h if n else None)
        states.append([*rng.uniform(-6, 6, 2), np.hypot(*v), math.atan2(v[1], v[0])])
    states = np.array(states)
    a = ModeEvidence(graph, params, backend="numpy").run(hists, states)
    b = ModeEvidence(graph, params, backend="numba").run(hists, states)
    np.testing.assert_allclose(a.log_w, b.log_w, atol=1e-9)
    np.testing.assert_allclose(a.q, b.q, atol=1e-9)
    np.testing.assert_allclose(a.mean_speed, b.mean_speed, atol=1e-12)
    np.testing.assert_array_equal(a.n_obs, b.n_obs)


@pytest.mark.skipif(
    not __import__("prediction._kernel", fromlist=["HAVE_NUMBA"]).HAVE_NUMBA,
    reason="numba not installed (pedmpc[fast])",
)
def test_compiled_free_moments_equal_numpy():
    from prediction.imm import free_moments

    rng = np.random.default_rng(2)
    states = np.column_stack([rng.normal(size=(9, 2)), rng.uniform(0, 2, 9), rng.uniform(-3, 3, 9)])
    a = rng.normal(size=(9, 4, 4))
    cov = 0.01 * a @ a.transpose(0, 2, 1)
    q = rng.uniform(0, 0.3, 9)
    ref = free_moments(states, cov, q, 0.1, 60, backend="numpy")
    fast = free_moments(states, cov, q, 0.1, 60, backend="numba")
    np.testing.assert_allclose(fast[0], ref[0], atol=1e-12)
    np.testing.assert_allclose(fast[1], ref[1], atol=1e-12)


def test_tracker_predicts_through_missing_samples(graph):
    """Position-only updates with missing samples: the prediction starts at the last finite
    position with the last complete window's velocity, never NaN."""
    tr = IMMPredictor(graph).tracker()
    for k in range(10):
        tr.update([0.2, -5 + 0.12 * k])
    for n_missing in (1, 6):  # within and beyond one velocity window
        for _ in range(n_missing):
            tr.update([np.nan, np.nan])
        state = tr.current_state()
        np.testing.assert_allclose(state, [0.2, -5 + 0.12 * 9, 1.2, math.pi / 2], atol=1e-9)
        pred = tr.predict(20)
        assert pred is not None
        assert all(np.all(np.isfinite(b.means)) and np.all(np.isfinite(b.covs)) for b in pred.branches)
