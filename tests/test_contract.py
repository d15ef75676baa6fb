"""Contract tests run over every predictor: same interface, shapes, purity, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from prediction import LQRPredictor, Prediction, Predictor, paper_intersection
from prediction.baselines import ConstantVelocityPredictor, GridParams, RLPredictor
from tests.conftest import X0_PAPER

_GRAPH = paper_intersection()


def _rl(tmp_path_factory):
    cache = tmp_path_factory.mktemp("rl-cache")
    return RLPredictor(_GRAPH, goals={"g": (10.0, 3.5), "N_w": (-3.5, 20.0)},
                       grid_params=GridParams(resolution=0.5), cache_dir=cache)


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
    np.testing.assert_allclose(pred.means[:, 0, :2], np.broadcast_to(X0_PAPER[:2], (pred.n_branches, 2)),
                               atol=1e-9)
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
