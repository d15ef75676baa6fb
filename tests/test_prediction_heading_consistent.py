"""Heading-consistent LQR segments: the state maps, and fast path == step-by-step reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from prediction import LQRPredictor, ModelParams
from prediction._kernel import HAVE_NUMBA
from prediction.lqr import heading_consistent_state, switch_state
from tests.test_prediction_backends import _same
from tests.test_prediction_branching import _GRAPH

_PARAMS = ModelParams(q=3e-4, switch_distance=0.5, v_ref=1.2)


def _world_velocity(x: np.ndarray, heading: float, v_ref: float) -> np.ndarray:
    """Velocity of the linearised model at ``x``: along-strip ``v``, lateral
    ``v_ref (theta - heading)``."""
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-u[1], u[0]])
    return x[2] * u + v_ref * (x[3] - heading) * n


@given(v=st.floats(0.0, 1.8), th=st.floats(-math.pi, math.pi), hd=st.floats(-math.pi, math.pi))
def test_heading_consistent_state_keeps_the_true_velocity(v, th, hd):
    x = np.array([1.0, 2.0, v, th])  # v / v_ref <= 1.5 < pi / 2: below the cap
    out, P = heading_consistent_state(x, np.eye(4) * 0.01, hd, 1.2)
    np.testing.assert_allclose(
        _world_velocity(out, hd, 1.2), v * np.array([math.cos(th), math.sin(th)]), atol=1e-9
    )
    assert np.all(np.linalg.eigvalsh(P) >= -1e-15)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_large_lateral_speed_is_capped_not_reversed(backend):
    """v sin(dth) / v_ref above pi would wrap the heading error and reverse the lateral speed;
    the cap keeps its sign (here 2.2 m/s at 1.2 rad off a 0.6 m/s reference)."""
    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("numba not installed (pedmpc[fast])")
    hd = math.pi / 2
    x = np.array([-3.3, -14.0, 2.2, hd - 1.2])
    out, _ = heading_consistent_state(x, np.eye(4) * 0.01, hd, 0.6)
    assert out[3] - hd == pytest.approx(-math.pi / 2)
    lqr = LQRPredictor(_GRAPH, ModelParams(v_ref=0.6), backend=backend, heading_consistent=True)
    pred = lqr.predict_rooted(x[None], [[("S_w->C_sw", 1.0)]], horizon=5, cov0=np.eye(4)[None] * 0.01)[0]
    step = pred.branches[0].means[1, :2] - x[:2]
    true = 0.1 * 2.2 * np.array([math.cos(x[3]), math.sin(x[3])])
    assert np.sign(step[0]) == np.sign(true[0])  # lateral (east) component keeps its sign


@given(
    v=st.floats(0.0, 1.6),
    dth=st.floats(-1.0, 1.0),
    h1=st.floats(-math.pi, math.pi),
    h2=st.floats(-math.pi, math.pi),
)
def test_switch_state_hands_the_velocity_over(v, dth, h1, h2):
    x = np.array([0.0, 0.0, v, h1 + dth])  # |world velocity| <= 2.2 m/s: below the cap at 1.4
    out, _ = switch_state(x, np.eye(4) * 0.01, h1, 1.1, h2, 1.4)
    np.testing.assert_allclose(_world_velocity(out, h2, 1.4), _world_velocity(x, h1, 1.1), atol=1e-9)


def _predictor(backend: str) -> LQRPredictor:
    return LQRPredictor(_GRAPH, _PARAMS, backend=backend, heading_consistent=True)


def _stepwise() -> LQRPredictor:
    p = _predictor("numpy")
    p._stepwise = True
    return p


_ROOTS = [[("S_w->C_sw", 1.0)], [("S_w->C_sw", 0.5), ("C_sw->W_s", 0.5)]]


@pytest.mark.parametrize("roots", _ROOTS)
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_fast_path_equals_step_by_step_reference(backend, roots):
    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("numba not installed (pedmpc[fast])")
    state = np.array([[-3.3, -12.0, 1.3, math.pi / 2 + 0.5]])
    cov = np.diag([0.01, 0.01, 0.02, 0.01])[None]
    fast = _predictor(backend).predict_rooted(state, [roots], horizon=150, cov0=cov)[0]
    ref = _stepwise().predict_rooted(state, [roots], horizon=150, cov0=cov)[0]
    assert fast.n_branches > 1  # the tree branches at the corner
    _same(fast, ref)


def test_the_paper_model_is_unchanged_by_default():
    state = np.array([-3.5, -10.0, 1.0, math.pi / 2 + 0.4])
    paper = LQRPredictor(_GRAPH, _PARAMS).predict(state, horizon=120)
    hc = LQRPredictor(_GRAPH, _PARAMS, heading_consistent=True)
    roots = [[(b.edges[0], 1.0) for b in paper.branches[:1]]]
    consistent = hc.predict_rooted(state[None], roots, horizon=120, cov0=hc.initial_cov[None])[0]
    # the paper's model walks along the strip at the full speed; the consistent one at
    # v cos(dtheta) at first, so it is behind after one step
    step1_paper = paper.branches[0].means[1, 1] - state[1]
    step1_hc = consistent.branches[0].means[1, 1] - state[1]
    assert step1_hc < step1_paper
    assert step1_hc == pytest.approx(0.1 * 1.0 * math.cos(0.4), rel=0.05)
