"""Branching on the paper's intersection, the output contract, ellipses and invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from prediction import LQRPredictor, Prediction, chi2_quantile, paper_intersection
from tests.conftest import GOAL_PAPER, X0_PAPER


def _edge_of_point(graph, point, heading):
    return graph.locate(np.array([point[0], point[1], 1.0, heading]))[0].edge.id


def test_branches_are_valid_walks_with_product_weights(paper_graph, paper_predictor):
    pred = paper_predictor.predict(X0_PAPER, horizon=200)
    seqs = [b.edges for b in pred.branches]
    assert len(set(seqs)) == len(seqs) > 1
    assert all(s[0] == "S_w->C_sw" for s in seqs)
    for b in pred.branches:
        expected_w = 1.0
        for a, nxt in zip(b.edges, b.edges[1:], strict=False):
            succ = [e.id for e in paper_graph.successors(a)]
            assert nxt in succ and not paper_graph.is_reverse(a, nxt)
            expected_w /= len(succ)
        assert b.weight == pytest.approx(expected_w)
        assert len(b.switch_steps) == len(b.edges) - 1
        assert list(b.switch_steps) == sorted(b.switch_steps)
        assert b.means.shape == (201, 4) and b.covs.shape == (201, 4, 4)
    assert pred.weights.sum() == pytest.approx(1.0)


def test_every_switch_spawns_all_successors(paper_graph, paper_predictor):
    pred = paper_predictor.predict(X0_PAPER, horizon=200)
    prefixes = {b.edges[: i + 1] for b in pred.branches for i in range(len(b.edges))}
    children = {
        p: {q[len(p)] for q in prefixes if len(q) == len(p) + 1 and q[: len(p)] == p} for p in prefixes
    }
    switched = [p for p, c in children.items() if c]
    assert len(switched) >= 3  # the paper's x0 branches at least at three nodes in 20 s
    assert {p: children[p] for p in switched} == {
        p: {e.id for e in paper_graph.successors(p[-1])} for p in switched
    }
    leaves = {p for p, c in children.items() if not c}
    assert leaves == {b.edges for b in pred.branches}  # a prefix without children is a branch


def test_switch_happens_when_mean_is_within_d_of_end_node(paper_graph, paper_predictor):
    d = paper_predictor.params.switch_distance
    pred = paper_predictor.predict(X0_PAPER, horizon=200)
    n_checked = 0
    for b in pred.branches:
        starts = (0,) + b.switch_steps
        assert len(b.edges) == len(b.switch_steps) + 1
        for edge, k0, k1 in zip(b.edges[:-1], starts[:-1], b.switch_steps, strict=True):
            n_checked += 1
            g = paper_graph.geometry(edge)
            remaining = g.length - (b.means[k0 : k1 + 1, :2] - g.p0) @ g.direction
            assert remaining[-1] <= d + 1e-9
            assert np.all(remaining[1:-1] > d)  # not earlier (step k0 itself may be within d)
    assert n_checked >= 13  # every branch switches at least once in 20 s


def test_first_bifurcation_from_paper_x0(paper_predictor):
    pred = paper_predictor.predict(X0_PAPER, horizon=80)
    second = {b.edges[1] for b in pred.branches if len(b.edges) > 1}
    assert second == {"C_sw->C_se", "C_sw->W_s", "C_sw->C_nw"}  # no U-turn back south


def test_shortest_path_branches_reach_the_goal(paper_graph, paper_predictor):
    goal_edge = _edge_of_point(paper_graph, GOAL_PAPER, 0.0)
    paths = paper_graph.shortest_paths("S_w->C_sw", goal_edge)
    assert len(paths) == 2  # the intersection is symmetric: north-then-east and east-then-north
    pred = paper_predictor.predict(X0_PAPER, horizon=240)
    for path in paths:
        (branch,) = [b for b in pred.branches if b.edges[: len(path)] == path]
        # the mean passes the goal's cross-section of the sidewalk (the paper's tuning
        # q/r = 0.02 rounds corners, so the mean may overshoot the centre line laterally)
        k = int(np.argmax(branch.means[:, 0] >= GOAL_PAPER[0]))
        assert branch.means[k, 0] >= GOAL_PAPER[0]
        assert abs(branch.means[k, 1] - GOAL_PAPER[1]) < 2.0
        assert branch.edges[-1] == goal_edge


def test_ellipse_semi_axes_are_sqrt_chi2_times_eigenvalues(paper_predictor):
    pred = paper_predictor.predict(X0_PAPER, horizon=120)
    for p in (0.5, 0.95, 0.99):
        ell = pred.ellipses(p)
        k = scipy.stats.chi2.ppf(p, 2)
        assert chi2_quantile(p) == pytest.approx(k, rel=1e-12)
        lam = np.linalg.eigvalsh(pred.covs[:, :, :2, :2])[..., ::-1]
        np.testing.assert_allclose(ell.semi_axes, np.sqrt(k * lam), rtol=1e-9, atol=1e-12)
        # boundary points satisfy z^T E z = 1 and have Mahalanobis^2 = chi2 quantile
        t = np.linspace(0, 2 * np.pi, 7)
        b, s = 0, 60
        a1, a2 = ell.semi_axes[b, s]
        ca, sa = math.cos(ell.angles[b, s]), math.sin(ell.angles[b, s])
        z = np.stack(
            [a1 * np.cos(t) * ca - a2 * np.sin(t) * sa, a1 * np.cos(t) * sa + a2 * np.sin(t) * ca], axis=1
        )
        np.testing.assert_allclose(np.einsum("ni,ij,nj->n", z, ell.shape_matrices[b, s], z), 1.0)
        Sigma = pred.covs[b, s, :2, :2]
        np.testing.assert_allclose(np.einsum("ni,ij,nj->n", z, np.linalg.inv(Sigma), z), k)
    assert chi2_quantile(0.99) == pytest.approx(9.2103, abs=1e-4)


def test_inflated_shape_matrix_contains_the_minkowski_sum(paper_predictor):
    ell = paper_predictor.predict(X0_PAPER, horizon=20).ellipses()
    E = ell.inflated_shape_matrices(1.0)[0, 10]
    a = ell.semi_axes[0, 10]
    grown = np.sqrt(np.sort(1.0 / np.linalg.eigvalsh(E))[::-1])
    assert np.all(grown >= a + 1.0 - 1e-12)  # never smaller than growing both axes


@settings(max_examples=80, deadline=None)
@given(a=st.floats(0.05, 10.0), ratio=st.floats(0.05, 1.0), r=st.floats(0.0, 3.0), angle=st.floats(-3.2, 3.2))
def test_inflated_ellipse_contains_ellipse_plus_disc(a, ratio, r, angle):
    from prediction.gaussian import inflate_axes, shape_matrix_from_axes

    b = a * ratio
    E = shape_matrix_from_axes(np.array([a, b]), np.array(angle), inflate=r)
    t = np.linspace(0.0, 2 * np.pi, 721)
    # boundary of the Minkowski sum: ellipse point + r * outward unit normal, rotated
    n = np.stack([b * np.cos(t), a * np.sin(t)], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = np.stack([a * np.cos(t), b * np.sin(t)], axis=1) + r * n
    c, s = math.cos(angle), math.sin(angle)
    p = p @ np.array([[c, s], [-s, c]])
    assert np.einsum("ni,ij,nj->n", p, E, p).max() <= 1.0 + 1e-9
    if ratio == 1.0:  # a disc grown by a disc: exact
        np.testing.assert_allclose(inflate_axes(np.array([a, a]), r), a + r)


def test_prune_keeps_consistent_branches(paper_predictor):
    pred = paper_predictor.predict(X0_PAPER, horizon=200)
    pruned = pred.prune(["S_w->C_sw", "C_sw->C_nw"])
    assert 0 < pruned.n_branches < pred.n_branches
    assert all(b.edges[:2] == ("S_w->C_sw", "C_sw->C_nw") for b in pruned.branches)
    assert pruned.weights.sum() == pytest.approx(1.0)
    assert pred.prune(["nowhere"]) is pred  # nothing consistent: unchanged, never empty


def test_predict_many_equals_predict(paper_predictor):
    states = np.array([X0_PAPER, [3.5, 12.0, 1.2, -np.pi / 2], [-12.0, 3.5, 0.8, 0.1]])
    many = paper_predictor.predict_many(states, horizon=150)
    for s, m in zip(states, many, strict=True):
        one = paper_predictor.predict(s, horizon=150)
        assert [b.edges for b in one.branches] == [b.edges for b in m.branches]
        for a, b in zip(one.branches, m.branches, strict=True):
            np.testing.assert_allclose(a.means, b.means, atol=1e-12)
            np.testing.assert_allclose(a.covs, b.covs, atol=1e-12)


def test_fast_path_equals_stepwise_reference_implementation(paper_graph):
    fast = LQRPredictor(paper_graph)
    slow = LQRPredictor(paper_graph)
    slow._stepwise = True
    for x0 in (X0_PAPER, [3.5, 15.0, 1.6, -np.pi / 2 + 0.3], [-15.0, -3.0, 0.5, 0.2]):
        a, b = fast.predict(x0, horizon=200), slow.predict(x0, horizon=200)
        assert [br.edges for br in a.branches] == [br.edges for br in b.branches]
        assert [br.switch_steps for br in a.branches] == [br.switch_steps for br in b.branches]
        for p, q in zip(a.branches, b.branches, strict=True):
            np.testing.assert_allclose(p.means, q.means, atol=1e-9)
            np.testing.assert_allclose(p.covs, q.covs, atol=1e-9)


def test_predict_is_pure(paper_predictor):
    x0 = X0_PAPER.copy()
    a = paper_predictor.predict(x0, horizon=100)
    b = paper_predictor.predict(x0, horizon=100)
    np.testing.assert_array_equal(x0, X0_PAPER)
    assert all(np.array_equal(p.covs, q.covs) for p, q in zip(a.branches, b.branches, strict=True))


_GRAPH = paper_intersection()
_PRED = LQRPredictor(_GRAPH)
_EDGES = list(_GRAPH.edge_ids)


@st.composite
def states_on_map(draw):
    eid = draw(st.sampled_from(_EDGES))
    g, e = _GRAPH.geometry(eid), _GRAPH.edge(eid)
    s = draw(st.floats(0.0, 1.0)) * g.length
    lat = draw(st.floats(-0.45, 0.45)) * e.width
    n = np.array([-g.direction[1], g.direction[0]])
    p = g.p0 + s * g.direction + lat * n
    v = draw(st.floats(0.0, 2.5))
    dth = draw(st.floats(-1.4, 1.4))
    return np.array([p[0], p[1], v, g.heading + dth])


@settings(max_examples=60, deadline=None)
@given(state=states_on_map(), horizon=st.integers(1, 160))
def test_covariances_spd_and_outputs_finite(state, horizon):
    pred = _PRED.predict(state, horizon=horizon)
    assert isinstance(pred, Prediction)
    covs = pred.covs
    assert np.all(np.isfinite(pred.means)) and np.all(np.isfinite(covs))
    np.testing.assert_allclose(covs, np.swapaxes(covs, -1, -2), atol=1e-12)
    assert np.linalg.eigvalsh(covs).min() > 0
    assert pred.weights.sum() == pytest.approx(1.0)
    ell = pred.ellipses()
    assert np.all(ell.semi_axes > 0) and np.all(ell.semi_axes[..., 0] >= ell.semi_axes[..., 1])
    np.testing.assert_array_equal(ell.centers, pred.means[:, :, :2])


@pytest.mark.parametrize("turn_deg", [0.0, 13.0, -13.0])
def test_pedestrian_about_to_reach_a_node_keeps_every_onward_edge(turn_deg):
    """Within the switch distance of a node, a pedestrian located on its edge and on the
    straight-on successor must still get a branch along every other successor (a corner's
    turn onto a zebra is more than 90 deg from its heading, so it is not located itself).

    Regression: the incoming edge used to be dropped with all its successors but the located
    one, so a walker turning onto the zebra at a corner had only the straight-on branch."""
    from scenarios.geometry import walk_graph

    graph = walk_graph()
    pred = LQRPredictor(graph)
    d = pred.params.switch_distance
    checked = 0
    for edge in graph.edge_ids:
        succ = {e.id for e in graph.successors(edge)}
        if len(succ) < 2:
            continue
        g = graph.geometry(edge)
        heading = math.atan2(g.direction[1], g.direction[0]) + math.radians(turn_deg)
        xy = g.p0 + g.direction * (g.length - 0.5 * d)
        state = np.array([xy[0], xy[1], 1.3, heading])
        located = {loc.edge.id for loc in graph.locate(state)}
        if not (located & succ):
            continue  # only the edge itself is located: the ordinary switch covers this
        first = set()
        for b in pred.predict(state, horizon=30).branches:
            first.add(b.edges[0])
            if len(b.edges) > 1:
                first.add(b.edges[1])
        reversal = {
            s
            for s in succ
            if math.cos(heading - math.atan2(*graph.geometry(s).direction[::-1]))
            <= math.cos(math.radians(135))
        }
        assert succ - reversal <= first, (edge, succ, first)
        assert not (first & reversal)
        checked += 1
    assert checked >= 8
