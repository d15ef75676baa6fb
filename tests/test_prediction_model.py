"""The paper's model: ZOH, LQR, closed loop, straight-edge behaviour against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from prediction import LQRPredictor, ModelParams, WalkGraph, discretize_zoh, dlqr_gain
from prediction.graph import Edge, Node
from prediction.model import closed_loop, unicycle_jacobians, unicycle_rk4


def test_zoh_double_integrator_closed_form():
    A, B = discretize_zoh(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), 0.1)
    np.testing.assert_allclose(A, [[1.0, 0.1], [0.0, 1.0]], atol=1e-14)
    np.testing.assert_allclose(B, [[0.005], [0.1]], atol=1e-14)


@pytest.mark.parametrize("v, theta", [(1.3, 0.0), (0.7, 2.1), (1.9, -1.0)])
def test_zoh_unicycle_matches_integral_of_expm(v, theta):
    Ac, Bc = unicycle_jacobians(v, theta)
    ts = 0.1
    A, B = discretize_zoh(Ac, Bc, ts)
    np.testing.assert_allclose(A, scipy.linalg.expm(Ac * ts), atol=1e-13)
    B_int, _ = scipy.integrate.quad_vec(lambda t: scipy.linalg.expm(Ac * t) @ Bc, 0.0, ts)
    np.testing.assert_allclose(B, B_int, atol=1e-12)


@pytest.mark.parametrize("q", [10.0, 1.0, 0.1, 0.02])
def test_dare_residual_and_stability(q):
    params = ModelParams(q=q, r=1.0)
    A, B, K, AK = closed_loop(1.3, params)
    _, P = dlqr_gain(A, B, params.Q, params.R)
    Q, R = params.Q, params.R
    residual = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.abs(residual).max() < 1e-9 * max(1.0, np.abs(P).max())
    assert np.max(np.abs(np.linalg.eigvals(AK))) < 1.0


def test_scalar_lqr_closed_form():
    # x+ = a x + b u, cost q x^2 + r u^2: P solves b^2 P^2 + (r - a^2 r - q b^2) P - q r = 0
    a, b, q, r = 1.2, 0.5, 2.0, 0.3
    K, P = dlqr_gain(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[r]]))
    c2, c1, c0 = b * b, r - a * a * r - q * b * b, -q * r
    p_exact = (-c1 + math.sqrt(c1 * c1 - 4 * c2 * c0)) / (2 * c2)
    assert P[0, 0] == pytest.approx(p_exact, rel=1e-10)
    assert K[0, 0] == pytest.approx(a * b * p_exact / (r + b * b * p_exact), rel=1e-10)


def test_rk4_straight_line():
    x = unicycle_rk4(np.array([1.0, 2.0, 1.5, 0.3]), np.zeros(2), 0.1)
    np.testing.assert_allclose(x, [1 + 0.15 * math.cos(0.3), 2 + 0.15 * math.sin(0.3), 1.5, 0.3])


def _long_edge_graph(heading: float, length: float = 2000.0) -> WalkGraph:
    end = (length * math.cos(heading), length * math.sin(heading))
    return WalkGraph([Node("a", 0.0, 0.0), Node("b", *end)], [Edge("a->b", "a", "b", 3.0, 1.3)])


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
def test_straight_edge_mean_speed_and_lyapunov_covariance(heading):
    graph = _long_edge_graph(heading)
    params = ModelParams()
    pred = LQRPredictor(graph, params)
    c, s = math.cos(heading), math.sin(heading)
    # on the centre line at v_ref: the mean advances exactly v_ref * ts per step
    x0 = np.array([5 * c, 5 * s, 1.3, heading])
    out = pred.predict(x0, horizon=400)
    assert out.n_branches == 1
    steps = np.diff(out.branches[0].means[:, :2], axis=0)
    np.testing.assert_allclose(np.hypot(steps[:, 0], steps[:, 1]), 1.3 * 0.1, atol=1e-12)
    # the covariance converges to the discrete Lyapunov solution of A_K (world frame)
    _, _, _, AK = closed_loop(1.3, params)
    T = np.eye(4)
    T[:2, :2] = [[c, s], [-s, c]]
    AKw = T.T @ AK @ T
    P_inf = scipy.linalg.solve_discrete_lyapunov(AKw, params.W)
    np.testing.assert_allclose(out.branches[0].covs[-1], P_inf, rtol=1e-6, atol=1e-9)
    # off the centre line and slow: the mean converges to the line and to v_ref
    x1 = np.array([5 * c - 0.6 * s, 5 * s + 0.6 * c, 0.5, heading + 0.4])
    m = pred.predict(x1, horizon=400).branches[0].means[-1]
    lateral = -s * m[0] + c * m[1]
    assert abs(lateral) < 1e-3 and m[2] == pytest.approx(1.3, abs=1e-3)
    assert math.cos(m[3] - heading) == pytest.approx(1.0, abs=1e-6)


def test_dead_end_reference_stops_at_end_node():
    graph = _long_edge_graph(0.3, length=8.0)
    out = LQRPredictor(graph).predict([0.0, 0.0, 1.3, 0.3], horizon=300)
    (branch,) = out.branches
    end = graph.nodes["b"].xy
    assert np.hypot(*(branch.means[-1, :2] - end)) < 0.05
    assert abs(branch.means[-1, 2]) < 0.05
    assert branch.edges == ("a->b",)


def test_relinearised_equals_reference_model_on_the_reference():
    graph = _long_edge_graph(0.4)
    x0 = np.array([0.0, 0.0, 1.3, 0.4])  # exactly on the reference: both linearisation points agree
    a = LQRPredictor(graph).predict(x0, horizon=100).branches[0]
    b = LQRPredictor(graph, model="relinearised").predict(x0, horizon=100).branches[0]
    np.testing.assert_allclose(a.means, b.means, atol=1e-9)
    np.testing.assert_allclose(a.covs, b.covs, rtol=1e-4, atol=1e-9)


def test_relinearised_differs_off_reference(paper_graph):
    x0 = np.array([-3.5, -10.0, 1.0, np.pi / 2 + 0.3])
    a = LQRPredictor(paper_graph).predict(x0, horizon=60)
    b = LQRPredictor(paper_graph, model="relinearised").predict(x0, horizon=60)
    assert [br.edges for br in a.branches] == [br.edges for br in b.branches]
    pairs = zip(a.branches, b.branches, strict=True)
    gap = max(np.abs(p.means[:, :2] - q.means[:, :2]).max() for p, q in pairs)
    assert 1e-4 < gap < 1.0
