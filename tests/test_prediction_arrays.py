"""The array-native path: PredictionArrays equal the Branch view, batches, ellipses, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prediction import (
    ArrayWorkspace,
    InputError,
    LQRPredictor,
    MapError,
    ModelParams,
    ParameterError,
    Prediction,
    PredictionArrays,
    get_map,
)
from prediction._kernel import HAVE_NUMBA
from prediction.baselines.constant_velocity import ConstantVelocityPredictor
from tests.conftest import X0_PAPER

needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed (pedmpc[fast])")
BACKEND = "numba" if HAVE_NUMBA else "numpy"
MAPS = ("paper_intersection", "dut_intersection", "vru_intersection")
_GRAPHS = {name: get_map(name) for name in MAPS}


def _states_on(graph, n: int, seed: int) -> np.ndarray:
    """``n`` states on strips of ``graph``, heading about along their strip."""
    arr = graph.arrays()
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        e = rng.integers(len(graph.edge_ids))
        p = arr["p0"][e] + rng.uniform(0.05, 0.95) * arr["length"][e] * arr["direction"][e]
        out.append([p[0], p[1], rng.uniform(0.4, 1.6), arr["heading"][e] + rng.normal(0, 0.2)])
    return np.array(out)


def _assert_same(arr: PredictionArrays, pred: Prediction, atol: float = 1e-12) -> None:
    """One pedestrian's arrays equal its Prediction (edges, switches, weights, means, covs)."""
    assert arr.n_pedestrians == 1 and arr.n_branches == pred.n_branches
    for row, sw, b in zip(arr.edges, arr.switch_steps, pred.branches, strict=True):
        n = len(b.edges)
        assert tuple(arr.edge_ids[k] for k in row[:n]) == b.edges
        assert np.all(row[n:] == -1)
        assert tuple(sw[1:n]) == b.switch_steps and sw[0] == (0 if n else -1)
    np.testing.assert_allclose(arr.weights, pred.weights, rtol=0, atol=atol)
    np.testing.assert_allclose(arr.means, pred.means, rtol=0, atol=atol)
    np.testing.assert_allclose(arr.pos_covs, pred.covs[:, :, :2, :2], rtol=0, atol=atol)
    full = arr.covs is not None  # the full covariances when the arrays have them
    np.testing.assert_allclose(
        arr.covs if full else arr.pos_covs, pred.covs if full else pred.covs[:, :, :2, :2], rtol=0, atol=atol
    )


@pytest.mark.parametrize("heading_consistent", [False, True])
@pytest.mark.parametrize("name", MAPS)
def test_arrays_equal_the_branch_view(name, heading_consistent):
    graph = _GRAPHS[name]
    params = ModelParams(v_ref=1.2) if heading_consistent else None
    lqr = LQRPredictor(graph, params, backend=BACKEND, heading_consistent=heading_consistent)
    n_branching = 0
    for state in _states_on(graph, 6, seed=len(name)):
        pred = lqr.predict(state, horizon=150)
        n_branching += pred.n_branches > 1
        _assert_same(lqr.predict_arrays(state, horizon=150, full_cov=True), pred)
        _assert_same(lqr.predict_arrays(state, horizon=150), pred)
    assert n_branching >= 1


def test_paper_x0_arrays_branch_and_round_trip(paper_graph):
    lqr = LQRPredictor(paper_graph, backend=BACKEND)
    pred = lqr.predict(X0_PAPER, horizon=200)
    arr = lqr.predict_arrays(X0_PAPER, horizon=200, full_cov=True)
    assert arr.n_branches == pred.n_branches == 13
    _assert_same(arr, pred)
    back = arr.to_prediction()
    _assert_same(PredictionArrays.from_prediction(back, paper_graph.edge_ids), pred, atol=0.0)
    assert [b.edges for b in back.branches] == [b.edges for b in pred.branches]
    assert [b.weight for b in back.branches] == [b.weight for b in pred.branches]
    np.testing.assert_array_equal(back.covs, pred.covs)


def test_float32_is_close_to_float64(paper_graph):
    lqr = LQRPredictor(paper_graph, backend=BACKEND)
    a64 = lqr.predict_arrays(X0_PAPER, horizon=200, full_cov=True)
    a32 = lqr.predict_arrays(X0_PAPER, horizon=200, full_cov=True, dtype=np.float32)
    assert a32.means.dtype == a32.pos_covs.dtype == a32.covs.dtype == np.float32
    np.testing.assert_allclose(a32.means, a64.means, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(a32.covs, a64.covs, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(a32.edges, a64.edges)
    np.testing.assert_array_equal(a32.weights, a64.weights)
    pos32 = lqr.predict_arrays(X0_PAPER, horizon=200, dtype="float32")
    np.testing.assert_array_equal(pos32.pos_covs, a32.pos_covs)


def _batch_states() -> np.ndarray:
    rng = np.random.default_rng(5)
    states = np.tile(X0_PAPER, (12, 1))
    states[:, 1] += rng.uniform(-8.0, 5.0, 12)
    states[:, 2] = rng.uniform(0.6, 1.8, 12)
    states[:, 3] += rng.uniform(-0.3, 0.3, 12)
    return states


@pytest.mark.parametrize("full_cov", [False, True])
def test_batch_equals_per_pedestrian_calls(paper_graph, full_cov):
    lqr = LQRPredictor(paper_graph, backend=BACKEND)
    states = _batch_states()
    batch = lqr.predict_batch_arrays(states, horizon=160, full_cov=full_cov)
    assert batch.n_pedestrians == len(states)
    assert batch.offsets[0] == 0 and batch.offsets[-1] == batch.n_branches
    many = lqr.predict_many(states, horizon=160)
    for i, state in enumerate(states):
        one = lqr.predict_arrays(state, horizon=160, full_cov=full_cov)
        part = batch.pedestrian(i)
        for field in ("means", "pos_covs", "weights", "edges", "switch_steps"):
            np.testing.assert_array_equal(getattr(part, field), getattr(one, field))
        _assert_same(part, many[i])
    assert batch.branch_counts.sum() == batch.n_branches
    assert np.allclose([batch.weights[batch.branches_of(i)].sum() for i in range(len(states))], 1)


def test_a_large_batch_and_a_workspace_give_the_same_arrays(paper_graph):
    lqr = LQRPredictor(paper_graph, backend=BACKEND)
    states = np.tile(_batch_states(), (5, 1))  # 60 pedestrians: outputs above the inline size
    ref = [lqr.predict_arrays(s, horizon=200) for s in states[:3]]
    ws = ArrayWorkspace()
    first = lqr.predict_batch_arrays(states, horizon=200, workspace=ws)
    plain = lqr.predict_batch_arrays(states, horizon=200)
    np.testing.assert_array_equal(first.means, plain.means)
    np.testing.assert_array_equal(first.pos_covs, plain.pos_covs)
    for i in range(3):
        np.testing.assert_array_equal(plain.pedestrian(i).means, ref[i].means)
    held = ws.nbytes
    second = lqr.predict_batch_arrays(states[:40], horizon=200, workspace=ws)
    assert ws.nbytes == held and np.shares_memory(first.means, second.means)
    np.testing.assert_array_equal(second.means, plain.means[: second.n_branches])


def test_ellipses_from_arrays_equal_prediction_ellipses(paper_graph):
    lqr = LQRPredictor(paper_graph, backend=BACKEND)
    pred = lqr.predict(X0_PAPER, horizon=200)
    for arr in (
        lqr.predict_arrays(X0_PAPER, horizon=200),
        lqr.predict_arrays(X0_PAPER, horizon=200, full_cov=True),
    ):
        for conf in (0.9, 0.99):
            a, b = arr.ellipses(conf), pred.ellipses(conf)
            assert a.confidence == b.confidence
            for field in ("centers", "semi_axes", "angles", "shape_matrices", "weights"):
                np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            arr.shape_matrices(0.99, inflate=0.5),
            pred.ellipses(0.99).inflated_shape_matrices(0.5),
            rtol=1e-12,
        )


@needs_numba
@pytest.mark.parametrize("heading_consistent", [False, True])
def test_numpy_and_numba_paths_give_the_same_arrays(paper_graph, heading_consistent):
    kw = {"heading_consistent": heading_consistent}
    fast = LQRPredictor(paper_graph, backend="numba", **kw)
    slow = LQRPredictor(paper_graph, backend="numpy", **kw)
    states = _batch_states()
    a = fast.predict_batch_arrays(states, horizon=180, full_cov=True)
    b = slow.predict_batch_arrays(states, horizon=180, full_cov=True)
    for field in ("offsets", "edges", "switch_steps"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-12)
    np.testing.assert_allclose(a.means, b.means, atol=1e-9)
    np.testing.assert_allclose(a.covs, b.covs, atol=1e-9)
    np.testing.assert_allclose(
        fast.predict_arrays(X0_PAPER, horizon=200).pos_covs,
        slow.predict_arrays(X0_PAPER, horizon=200).pos_covs,
        atol=1e-9,
    )


def test_branch_cap_applies_on_the_array_path(paper_graph):
    lqr = LQRPredictor(paper_graph, ModelParams(max_branches=4), backend=BACKEND)
    arr = lqr.predict_arrays(X0_PAPER, horizon=200, full_cov=True)
    assert arr.n_branches <= 4
    _assert_same(arr, lqr.predict(X0_PAPER, horizon=200))


def test_off_map_states_follow_the_policy(paper_graph):
    states = np.vstack([X0_PAPER, [30.0, 30.0, 1.0, 0.0], X0_PAPER + [0, 2.0, 0, 0]])
    with pytest.raises(MapError, match="no walking strip"):
        LQRPredictor(paper_graph, backend=BACKEND).predict_batch_arrays(states, horizon=50)
    cv = ConstantVelocityPredictor(ts=0.1)
    lqr = LQRPredictor(paper_graph, backend=BACKEND, off_map=cv)
    arr = lqr.predict_batch_arrays(states, horizon=50, full_cov=True)
    assert arr.branch_counts[1] == 1 and np.all(arr.pedestrian(1).edges == -1)
    _assert_same(arr.pedestrian(1), cv.predict(states[1], horizon=50, cov0=lqr.initial_cov))
    for i in (0, 2):
        _assert_same(arr.pedestrian(i), lqr.predict(states[i], horizon=50))
    nearest = LQRPredictor(paper_graph, backend=BACKEND, off_map="nearest")
    arr = nearest.predict_batch_arrays(states, horizon=50)
    np.testing.assert_array_equal(
        arr.pedestrian(1).means, nearest.predict_arrays(states[1], horizon=50).means
    )
    _assert_same(arr.pedestrian(1), nearest.predict(states[1], horizon=50))


@pytest.mark.parametrize(
    "call, kwargs, error, match",
    [
        ("one", {"state": [1.0, 2.0, 3.0]}, InputError, "state"),
        ("one", {"state": [-3.5, np.nan, 1.0, 1.5]}, InputError, "state"),
        ("one", {"state": X0_PAPER, "horizon": 0}, InputError, "horizon"),
        ("one", {"state": X0_PAPER, "horizon": -3}, InputError, "horizon"),
        ("one", {"state": X0_PAPER, "horizon": 2.5}, InputError, "horizon"),
        ("one", {"state": X0_PAPER, "dtype": np.int32}, ParameterError, "dtype"),
        ("one", {"state": X0_PAPER, "cov0": np.eye(3)}, InputError, "cov0"),
        ("one", {"state": X0_PAPER, "workspace": {}}, ParameterError, "workspace"),
        ("batch", {"states": np.zeros((3, 5))}, InputError, "states"),
        ("batch", {"states": np.array([X0_PAPER, [0.0, np.inf, 1.0, 0.0]])}, InputError, "states"),
        ("batch", {"states": np.array([X0_PAPER]), "horizon": True}, InputError, "horizon"),
        ("batch", {"states": np.array([X0_PAPER]), "cov0": np.ones((2, 4, 4))}, InputError, "cov0"),
    ],
)
def test_bad_input_names_the_argument(paper_graph, call, kwargs, error, match):
    lqr = LQRPredictor(paper_graph, backend=BACKEND)
    kw = {"horizon": 20} | kwargs
    fn = lqr.predict_arrays if call == "one" else lqr.predict_batch_arrays
    with pytest.raises(error, match=match):
        fn(**kw)


def test_conversions_and_packing(paper_graph):
    lqr = LQRPredictor(paper_graph, backend=BACKEND)
    empty = lqr.predict_batch_arrays(np.zeros((0, 4)), horizon=30)
    assert empty.n_pedestrians == 0 and empty.n_branches == 0 and empty.means.shape == (0, 31, 4)
    pos_only = lqr.predict_arrays(X0_PAPER, horizon=30)
    with pytest.raises(ParameterError, match="full_cov"):
        pos_only.to_prediction()
    preds = lqr.predict_many(_batch_states()[:4], horizon=30)
    packed = PredictionArrays.from_predictions(preds)
    assert packed.to_predictions()[2].n_branches == preds[2].n_branches
    both = PredictionArrays.concatenate([packed.pedestrian(3), packed.pedestrian(0)])
    _assert_same(both.pedestrian(1), preds[0], atol=0.0)
    assert both.astype(np.float32, full_cov=False).covs is None
    with pytest.raises(InputError, match="ts and horizon"):
        PredictionArrays.from_predictions([preds[0], lqr.predict(X0_PAPER, horizon=31)])
    assert math.isclose(float(packed.times[-1]), 3.0)


def test_read_only_inputs_are_accepted(paper_graph):
    lqr = LQRPredictor(paper_graph, backend=BACKEND)
    state = X0_PAPER.copy()
    state.flags.writeable = False
    cov = lqr.initial_cov.copy()
    cov.flags.writeable = False
    np.testing.assert_array_equal(
        lqr.predict_arrays(state, horizon=40, cov0=cov).means, lqr.predict_arrays(X0_PAPER, horizon=40).means
    )


def test_blas_is_pinned_in_the_numpy_path_and_can_be_fixed():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from prediction import set_blas_threads
    from prediction.lqr import _blas_single_thread

    def blas_threads() -> set[int]:
        return {d["num_threads"] for d in threadpoolctl.threadpool_info() if d["user_api"] == "blas"}

    with pytest.raises(ParameterError, match="n must be"):
        set_blas_threads(0)
    with threadpoolctl.threadpool_limits(limits=None, user_api="blas"):  # sizes restored on exit
        set_blas_threads(2)
        assert blas_threads() == {2}
        set_blas_threads(None)
        with _blas_single_thread():
            assert blas_threads() == {1}
        assert blas_threads() == {2}
        set_blas_threads(1)
        assert blas_threads() == {1}
        set_blas_threads(None)


@needs_numba
@pytest.mark.parametrize("full_cov", [False, True])
def test_the_prepared_path_equals_and_checks_like_the_general_path(paper_graph, monkeypatch, full_cov):
    """Once a horizon is prepared, predict_arrays and predict skip the general path (one
    compiled call); the results, the errors and the fresh arrays are the same."""
    import prediction.lqr as lqr_module

    lqr = LQRPredictor(paper_graph, backend="numba")
    general = lqr.predict_arrays(X0_PAPER, horizon=60, cov0=lqr.initial_cov, full_cov=full_cov)

    def general_path(*args, **kwargs):
        raise AssertionError("the prepared path took the general one")

    monkeypatch.setattr(lqr_module.LQRPredictor, "_compiled", general_path)
    a = lqr.predict_arrays(X0_PAPER, horizon=60, full_cov=full_cov)
    b = lqr.predict_arrays(list(X0_PAPER), horizon=60, full_cov=full_cov)
    for field in ("means", "pos_covs", "weights", "edges", "switch_steps", "offsets"):
        np.testing.assert_array_equal(getattr(a, field), getattr(general, field))
        assert not np.shares_memory(getattr(a, field), getattr(b, field))
    assert (a.covs is None) is (not full_cov)
    pred = lqr.predict(X0_PAPER, horizon=60)
    assert pred.n_branches == a.n_branches
    monkeypatch.undo()
    for bad, error in (
        ([-3.5, np.nan, 1.0, 1.5], InputError),
        ([1.0, 2.0, 3.0], InputError),
        ([30.0, 30.0, 1.0, 0.0], MapError),
    ):
        with pytest.raises(error):
            lqr.predict_arrays(np.array(bad), horizon=60, full_cov=full_cov)
        with pytest.raises(error):
            lqr.predict(np.array(bad), horizon=60)
    for horizon in (60.0, True):
        with pytest.raises(InputError, match="horizon"):
            lqr.predict_arrays(X0_PAPER, horizon=horizon, full_cov=full_cov)
    np.testing.assert_array_equal(lqr.predict_arrays(X0_PAPER, horizon=np.int64(60)).means, a.means)
