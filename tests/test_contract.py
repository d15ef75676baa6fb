"""Contract tests run over every predictor: same interface, shapes, purity, determinism."""

from __future__ import annotations

import inspect
from collections.abc import Callable

import numpy as np
import pytest

from prediction import (
    ArrayPredictor,
    BatchPredictor,
    FallbackPredictor,
    InputError,
    LQRPredictor,
    Prediction,
    Predictor,
    as_batch_predictor,
    get_map,
    paper_intersection,
    with_cv_fallback,
)
from prediction.baselines import ConstantVelocityPredictor, GridParams, RLPredictor
from tests.conftest import X0_PAPER

_GRAPH = paper_intersection()


def _rl(tmp_path_factory):
    cache = tmp_path_factory.mktemp("rl-cache")
    return RLPredictor(
        _GRAPH,
        goals={"g": (10.0, 3.5), "N_w": (-3.5, 20.0)},
        grid_params=GridParams(resolution=0.5),
        cache_dir=cache,
    )


@pytest.fixture(scope="module", params=["lqr", "lqr-relinearised", "cv", "rl"])
def predictor(request, tmp_path_factory) -> Predictor:
    return {
        "lqr": lambda: LQRPredictor(_GRAPH),
        "lqr-relinearised": lambda: LQRPredictor(_GRAPH, model="relinearised"),
        "cv": lambda: ConstantVelocityPredictor(),
        "rl": lambda: _rl(tmp_path_factory),
    }[request.param]()


def test_interface(predictor):
    assert isinstance(predictor, Predictor)
    assert isinstance(predictor.name, str) and predictor.ts == pytest.approx(0.1)


@pytest.mark.parametrize("horizon", [1, 30])
def test_shapes_weights_and_initial_state(predictor, horizon):
    pred = predictor.predict(X0_PAPER, horizon=horizon)
    assert isinstance(pred, Prediction) and pred.horizon == horizon
    assert pred.means.shape == (pred.n_branches, horizon + 1, 4)
    assert pred.covs.shape == (pred.n_branches, horizon + 1, 4, 4)
    assert pred.weights.sum() == pytest.approx(1.0) and np.all(pred.weights >= 0)
    np.testing.assert_allclose(
        pred.means[:, 0, :2], np.broadcast_to(X0_PAPER[:2], (pred.n_branches, 2)), atol=1e-9
    )
    covs = pred.covs[:, 1:]
    np.testing.assert_allclose(covs, np.swapaxes(covs, -1, -2), atol=1e-10)
    assert np.linalg.eigvalsh(covs[..., :2, :2]).min() > 0
    ell = pred.ellipses(0.99)
    assert ell.centers.shape == (pred.n_branches, horizon + 1, 2)
    assert ell.shape_matrices.shape == (pred.n_branches, horizon + 1, 2, 2)


def test_pure_and_deterministic(predictor):
    x0 = X0_PAPER.copy()
    a = predictor.predict(x0, horizon=20)
    b = predictor.predict(x0, horizon=20)
    np.testing.assert_array_equal(x0, X0_PAPER)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.covs, b.covs)


@pytest.mark.parametrize("bad", [[np.nan, 0, 1, 0], [0, 0, 1], [[0, 0, 1, 0]]])
def test_bad_state_is_a_value_error(predictor, bad):
    with pytest.raises(ValueError, match="state"):
        predictor.predict(np.array(bad, dtype=float), horizon=5)


def _shipped_batch_predictors() -> dict[str, Callable[[], object]]:
    from prediction.imm import IMMPredictor, imm_params

    dut = get_map("dut_intersection")
    return {
        "lqr": lambda: LQRPredictor(_GRAPH),
        "lqr-numpy": lambda: LQRPredictor(_GRAPH, backend="numpy"),
        "lqr-relinearised": lambda: LQRPredictor(_GRAPH, model="relinearised"),
        "fallback": lambda: with_cv_fallback(LQRPredictor(_GRAPH), ts=0.1),
        "imm": lambda: IMMPredictor(dut, imm_params("dut")),
        "cv (as_batch_predictor)": lambda: as_batch_predictor(ConstantVelocityPredictor()),
    }


def _states_for(p) -> np.ndarray:
    if isinstance(p, LQRPredictor | FallbackPredictor):
        return np.array(
            [X0_PAPER, X0_PAPER + [0.0, 2.0, 0.3, 0.1], [30.0, 30.0, 1.0, 0.0]][
                : 2 if isinstance(p, LQRPredictor) else 3
            ]
        )
    rng = np.random.default_rng(1)
    return np.column_stack([rng.uniform(-5, 5, (3, 2)), [1.0, 0.5, 1.4], [0.0, 1.5, -2.0]])


@pytest.mark.parametrize("name", list(_shipped_batch_predictors()))
def test_shipped_predictors_are_batch_predictors(name):
    """What the closed loop and the evaluation call: ``predict_many(states, *, horizon,
    cov0=None)``, one prediction per state, each equal to ``predict`` of that state."""
    p = _shipped_batch_predictors()[name]()
    assert isinstance(p, Predictor) and isinstance(p, BatchPredictor)
    params = inspect.signature(p.predict_many).parameters
    assert params["horizon"].kind is inspect.Parameter.KEYWORD_ONLY
    assert params["cov0"].default is None
    states = _states_for(p)
    many = p.predict_many(states, horizon=15)
    assert len(many) == len(states)
    for state, pred in zip(states, many, strict=True):
        one = p.predict(state, horizon=15)
        assert isinstance(pred, Prediction) and pred.ts == pytest.approx(p.ts)
        assert [b.edges for b in pred.branches] == [b.edges for b in one.branches]
        np.testing.assert_allclose(pred.means, one.means, rtol=0, atol=1e-12)
        np.testing.assert_allclose(pred.covs, one.covs, rtol=0, atol=1e-12)


def test_the_lqr_predictor_is_an_array_predictor_and_cv_gets_a_batch_method():
    lqr = LQRPredictor(_GRAPH)
    assert isinstance(lqr, ArrayPredictor) and as_batch_predictor(lqr) is lqr
    assert not isinstance(with_cv_fallback(lqr, ts=0.1), ArrayPredictor)
    cv = ConstantVelocityPredictor()
    batched = as_batch_predictor(cv)
    assert batched.name == cv.name and batched.ts == cv.ts
    cov = np.diag([0.1, 0.1, 0.2, 0.05])
    got = batched.predict_many(np.array([X0_PAPER, X0_PAPER]), horizon=5, cov0=cov)
    np.testing.assert_array_equal(got[1].covs, cv.predict(X0_PAPER, horizon=5, cov0=cov).covs)
    with pytest.raises(InputError, match="states"):
        batched.predict_many(X0_PAPER, horizon=5)
