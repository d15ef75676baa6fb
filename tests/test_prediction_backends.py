"""The compiled (numba) kernel, the numpy fast path and the step-by-step reference agree."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import prediction.lqr as lqr_module
from prediction import LQRPredictor, ModelParams, ParameterError, Prediction, get_map
from prediction._kernel import HAVE_NUMBA
from tests.conftest import X0_PAPER
from tests.test_prediction_branching import _GRAPH, states_on_map

needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed (pedmpc[fast])")


def _same(a, b, atol=1e-9):
    assert [br.edges for br in a.branches] == [br.edges for br in b.branches]
    assert [br.switch_steps for br in a.branches] == [br.switch_steps for br in b.branches]
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-12)
    np.testing.assert_allclose(a.means, b.means, atol=atol)
    np.testing.assert_allclose(a.covs, b.covs, atol=atol)


_NUMPY = LQRPredictor(_GRAPH, backend="numpy")
_NUMBA = LQRPredictor(_GRAPH, backend="numba") if HAVE_NUMBA else None


@needs_numba
@settings(max_examples=40, deadline=None)
@given(state=states_on_map())
def test_numba_equals_numpy(state):
    _same(_NUMBA.predict(state, horizon=180), _NUMPY.predict(state, horizon=180))


@needs_numba
def test_numba_batch_equals_numpy_batch():
    rng = np.random.default_rng(3)
    states = np.tile(X0_PAPER, (25, 1))
    states[:, 1] += rng.uniform(-8, 5, 25)
    states[:, 3] += rng.uniform(-0.5, 0.5, 25)
    for a, b in zip(
        _NUMBA.predict_many(states, horizon=120), _NUMPY.predict_many(states, horizon=120), strict=True
    ):
        _same(a, b)


def _capped_branches(full: Prediction, graph, cap: int, roots: list[str]) -> dict[tuple[str, ...], float]:
    """Edge sequence -> weight of the branches the cap keeps, derived from the uncapped tree
    from ``roots`` (in their located order): splits decided breadth first, successors in the
    graph's order; a split past the cap follows its first successor only, with that
    successor's uncapped share; weights renormalised (:attr:`ModelParams.max_branches`)."""
    prefixes = {b.edges[:i] for b in full.branches for i in range(1, len(b.edges) + 1)}
    assert {p for p in prefixes if len(p) == 1} == {(r,) for r in roots}
    count, leaves = len(roots), {}
    queue: deque[tuple[tuple[str, ...], float]] = deque([((r,), 1.0 / len(roots)) for r in roots])
    while queue:
        p, w = queue.popleft()
        succ = [e.id for e in graph.successors(p[-1])]
        kids = [p + (e,) for e in succ if p + (e,) in prefixes]
        if not kids:
            leaves[p] = w
            continue
        assert len(kids) == len(succ)  # an uncapped split follows every successor
        if count + len(kids) - 1 > cap:
            kids = kids[:1]
        count += len(kids) - 1
        queue.extend((k, w / len(succ)) for k in kids)
    total = sum(leaves.values())
    return {p: w / total for p, w in leaves.items()}


def _only_path(monkeypatch, backend: str) -> None:
    """Make every implementation but ``backend``'s fail if it is used."""

    def fail(*args, **kwargs):
        raise AssertionError(f"the {backend} backend used another implementation")

    if backend != "numba":
        monkeypatch.setattr(lqr_module, "predict_filled", fail)
        monkeypatch.setattr(lqr_module, "predict_state", fail)
        monkeypatch.setattr(lqr_module, "index_states", fail)
        monkeypatch.setattr(lqr_module, "index_roots", fail)
    if backend != "numpy":
        monkeypatch.setattr(LQRPredictor, "_grow_fast", fail)
    if backend != "relinearised":
        monkeypatch.setattr(LQRPredictor, "_grow_stepwise", fail)


_CAP_CASES = {  # map, state, cap
    "paper-cap4": ("paper_intersection", X0_PAPER, 4),
    "paper-cap7": ("paper_intersection", X0_PAPER, 7),
    # many reference speeds, three roots: the queue order is not the order of the speeds
    "students-cap64": ("learned_students001", np.array([3.067, 3.530, 0.561, 0.743]), 64),
}


@pytest.mark.parametrize(
    "backend, case",
    [(b, c) for b in ("numpy", "numba") for c in _CAP_CASES] + [("relinearised", "paper-cap7")],
)
def test_branch_cap_follows_the_first_successor_breadth_first(backend, case, monkeypatch):
    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("numba not installed")
    name, state, cap = _CAP_CASES[case]
    graph = get_map(name)
    kw = {"model": "relinearised"} if backend == "relinearised" else {"backend": backend}
    _only_path(monkeypatch, backend)
    full = LQRPredictor(graph, ModelParams(max_branches=10**4), **kw)
    capped = LQRPredictor(graph, ModelParams(max_branches=cap), **kw).predict(state, horizon=200)
    roots = [graph.edge_ids[s.edge] for s in full._initial_segments(0, state, np.eye(4))]
    expected = _capped_branches(full.predict(state, horizon=200), graph, cap, roots)
    full = full.predict(state, horizon=200)
    assert full.n_branches > cap >= capped.n_branches == len(expected) > 1
    assert [b.edges for b in capped.branches] == sorted(expected)
    np.testing.assert_allclose(capped.weights, [expected[b.edges] for b in capped.branches], rtol=1e-12)
    same = {b.edges: b for b in full.branches}  # a kept branch is a branch of the full tree
    for b in capped.branches:
        assert b.switch_steps == same[b.edges].switch_steps
        np.testing.assert_allclose(b.means, same[b.edges].means, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.covs, same[b.edges].covs, rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_branch_cap_counts_each_pedestrian_of_a_batch(backend, monkeypatch):
    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("numba not installed")
    _only_path(monkeypatch, backend)
    lqr = LQRPredictor(_GRAPH, ModelParams(max_branches=5), backend=backend)
    states = np.array([X0_PAPER, X0_PAPER + [0.0, 3.0, 0.2, 0.0]])
    for one, many in zip(
        (lqr.predict(s, horizon=200) for s in states), lqr.predict_many(states, horizon=200), strict=True
    ):
        assert 1 < one.n_branches <= 5
        assert [b.edges for b in one.branches] == [b.edges for b in many.branches]
        np.testing.assert_allclose(one.weights, many.weights, rtol=1e-12)


def _switch_step_reference(x, stopped, g, tab, ts, d, last):
    """The switch search step by step from step 1 (the arithmetic of the kernel; ``tab``: the
    kernel tables of the edge's speed, ``tab[0, s] = A_K^s``)."""
    if stopped:
        return last, False
    c, s = g[2], g[3]
    rx, ry = x[0] - g[0], x[1] - g[1]
    along0 = rx * c + ry * s
    ar0, vr = along0, g[6]
    e = (along0 - ar0, c * ry - s * rx, x[2] - vr, (x[3] - g[5] + math.pi) % (2.0 * math.pi) - math.pi)
    for k in range(1, last + 1):
        P = tab[0, k]
        err0 = P[0, 0] * e[0] + P[0, 1] * e[1] + P[0, 2] * e[2] + P[0, 3] * e[3]
        ref = ar0 + vr * (k * ts)
        if (ref + err0 >= g[4] - d) if g[7] > 0.5 else (ref >= g[4]):
            return k, True
    return last, False


@needs_numba
@settings(max_examples=300, deadline=None)
@given(
    edge=st.integers(0, len(_GRAPH.edge_ids) - 1),
    s=st.floats(-0.2, 1.2),
    lat=st.floats(-2.0, 2.0),
    v=st.floats(0.0, 3.0),
    dth=st.floats(-3.0, 3.0),
    k0=st.integers(0, 199),
    stopped=st.booleans(),
)
def test_switch_search_skips_only_steps_that_cannot_switch(edge, s, lat, v, dth, k0, stopped):
    from prediction._kernel import _switch_step, config, topology

    cfg, geo, tables, topo = _NUMBA._kernel_args(200)
    horizon, d, ts, *_ = config(cfg)
    g = geo[edge]
    tab = tables[topology(topo, len(geo))[0][edge]]
    p = g[:2] + s * g[4] * g[8:10] + lat * np.array([-g[9], g[8]])
    x = np.array([p[0], p[1], v, g[5] + dth])
    last = horizon - k0
    assert _switch_step(x, stopped, g, tab, ts, d, last) == _switch_step_reference(
        x, stopped, g, tab, ts, d, last
    )


def test_unknown_backend():
    with pytest.raises(ParameterError, match="backend"):
        LQRPredictor(_GRAPH, backend="cuda")
