"""Bad input gets a clear error naming the problem."""

from __future__ import annotations

import numpy as np
import pytest

from prediction import (
    DataError,
    Edge,
    InputError,
    IntersectionGeometry,
    LQRPredictor,
    MapError,
    ModelParams,
    Node,
    ParameterError,
    WalkGraph,
)
from prediction.baselines import ConstantVelocityPredictor
from tests.conftest import X0_PAPER


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_state(paper_predictor, bad):
    x = X0_PAPER.copy()
    x[2] = bad
    with pytest.raises(InputError, match="non-finite"):
        paper_predictor.predict(x, horizon=10)


@pytest.mark.parametrize("shape", [(3,), (5,), (2, 4), ()])
def test_wrong_state_shape(paper_predictor, shape):
    with pytest.raises(InputError, match="shape"):
        paper_predictor.predict(np.zeros(shape), horizon=10)


def test_wrong_states_shape_in_batch(paper_predictor):
    with pytest.raises(InputError, match=r"states must have shape \(N, 4\)"):
        paper_predictor.predict_many(np.zeros((3, 5)), horizon=10)


@pytest.mark.parametrize("h", [0, -3, 2.5, "10", True])
def test_bad_horizon(paper_predictor, h):
    with pytest.raises(InputError, match="horizon"):
        paper_predictor.predict(X0_PAPER, horizon=h)


def test_bad_cov0(paper_predictor):
    with pytest.raises(InputError, match="cov0"):
        paper_predictor.predict(X0_PAPER, horizon=5, cov0=np.eye(3))
    with pytest.raises(ParameterError, match="positive semi-definite"):
        paper_predictor.predict(X0_PAPER, horizon=5, cov0=-np.eye(4))
    with pytest.raises(InputError, match="non-finite"):
        paper_predictor.predict(X0_PAPER, horizon=5, cov0=np.full((4, 4), np.nan))


def test_off_map_state_names_nearest_edge(paper_predictor):
    with pytest.raises(MapError, match=r"on no walking strip of map 'paper_intersection' \(nearest edge"):
        paper_predictor.predict([0.0, 0.0, 1.0, 0.0], horizon=10)


def test_heading_against_every_strip():
    # on a two-way strip some direction always agrees within 90 deg: use a one-way strip
    g = WalkGraph([Node("a", 0, 0), Node("b", 10, 0)], [Edge("a->b", "a", "b")])
    with pytest.raises(MapError, match="heading is more than 90 deg"):
        LQRPredictor(g).predict([5.0, 0.0, 1.0, np.pi], horizon=5)


def test_off_map_fallbacks(paper_graph):
    nearest = LQRPredictor(paper_graph, off_map="nearest").predict([0.0, -10.0, 1.0, np.pi / 2], horizon=20)
    assert nearest.branches[0].edges[0] in ("S_w->C_sw", "S_e->C_se")
    cv = ConstantVelocityPredictor()
    out = LQRPredictor(paper_graph, off_map=cv).predict([0.0, 0.0, 1.0, 0.0], horizon=20)
    np.testing.assert_allclose(out.branches[0].means[-1, :2], [2.0, 0.0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"ts": 0.0}, "ts"),
        ({"q": -1.0}, "q"),
        ({"r": float("nan")}, "r"),
        ({"switch_distance": -0.1}, "switch_distance"),
        ({"W": np.eye(3)}, r"W must have shape \(4, 4\)"),
        ({"W": -np.eye(4)}, "positive semi-definite"),
        ({"v_ref": 0.0}, "v_ref"),
        ({"max_branches": 0}, "max_branches"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        ModelParams(**kwargs)


def test_anisotropic_noise_needs_relinearised_model(paper_graph):
    W = np.diag([0.05, 0.01, 0.03, 0.005])
    with pytest.raises(ParameterError, match="isotropic"):
        LQRPredictor(paper_graph, ModelParams(W=W))
    out = LQRPredictor(paper_graph, ModelParams(W=W), model="relinearised").predict(X0_PAPER, horizon=5)
    assert out.n_branches == 1


def test_bad_model_option(paper_graph):
    with pytest.raises(ParameterError, match="model"):
        LQRPredictor(paper_graph, model="quadratic")
    with pytest.raises(ParameterError, match="off_map"):
        LQRPredictor(paper_graph, off_map="ignore")


def test_graph_validation_errors():
    a, b = Node("a", 0, 0), Node("b", 5, 0)
    with pytest.raises(MapError, match="no edges"):
        WalkGraph([a, b], [])
    with pytest.raises(MapError, match="unknown end node 'c'"):
        WalkGraph([a, b], [Edge("a->c", "a", "c")])
    with pytest.raises(MapError, match="zero-length"):
        WalkGraph([a, Node("c", 0, 0)], [Edge("a->c", "a", "c")])
    with pytest.raises(MapError, match="duplicate edge id"):
        WalkGraph([a, b], [Edge("e", "a", "b"), Edge("e", "b", "a")])
    with pytest.raises(MapError, match="duplicate node"):
        WalkGraph([a, a], [Edge("e", "a", "a")])
    with pytest.raises(MapError, match="width"):
        WalkGraph([a, b], [Edge("e", "a", "b", width=0.0)])
    c, d = Node("c", 20, 0), Node("d", 25, 0)
    with pytest.raises(MapError, match=r"disconnected: 2 parts.*\{a, b\}.*\{c, d\}"):
        WalkGraph([a, b, c, d], [Edge("ab", "a", "b"), Edge("cd", "c", "d")])
    g = WalkGraph([a, b, c, d], [Edge("ab", "a", "b"), Edge("cd", "c", "d")], allow_disconnected=True)
    assert len(g.connected_parts()) == 2


def test_bad_geometry():
    with pytest.raises(ValueError, match="arm_length"):
        IntersectionGeometry(arm_length=3.0)
    with pytest.raises(ParameterError, match="road_width"):
        IntersectionGeometry(road_width=-1.0)


def test_missing_map_file(tmp_path):
    from prediction import load_map

    with pytest.raises(DataError, match="does not exist"):
        load_map(tmp_path / "nope.json")
