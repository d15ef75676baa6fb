"""The compiled (numba) kernel, the numpy fast path and the step-by-step reference agree."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from prediction import LQRPredictor, ModelParams, ParameterError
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
    for a, b in zip(_NUMBA.predict_many(states, horizon=120), _NUMPY.predict_many(states, horizon=120),
                    strict=True):
        _same(a, b)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_branch_cap_keeps_most_likely(backend):
    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("numba not installed")
    full = LQRPredictor(_GRAPH, backend=backend).predict(X0_PAPER, horizon=200)
    capped = LQRPredictor(_GRAPH, ModelParams(max_branches=4), backend=backend).predict(
        X0_PAPER, horizon=200
    )
    assert capped.n_branches <= 4 < full.n_branches
    assert capped.weights.sum() == pytest.approx(1.0)
    kept = {b.edges[:2] for b in capped.branches}
    assert all(len(e) == 2 and e[0] == "S_w->C_sw" for e in kept)


def test_unknown_backend():
    with pytest.raises(ParameterError, match="backend"):
        LQRPredictor(_GRAPH, backend="cuda")
