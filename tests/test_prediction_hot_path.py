"""The prepared single-pedestrian path of LQRPredictor: every kind of input, fresh arrays,
pickling, and the same values as the general path."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import prediction.lqr as lqr_module
from prediction import InputError, LQRPredictor, MapError
from prediction._kernel import HAVE_NUMBA
from tests.conftest import X0_PAPER

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed (pedmpc[fast])")
FIELDS = ("means", "pos_covs", "weights", "edges", "switch_steps", "offsets")


def _general(lqr: LQRPredictor, state, horizon: int, full_cov: bool):
    """The general path (an explicit cov0 equal to the default skips the prepared one)."""
    return lqr.predict_arrays(state, horizon=horizon, cov0=lqr.initial_cov, full_cov=full_cov)


def _assert_equal(a, b) -> None:
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert getattr(a, field).dtype == getattr(b, field).dtype
    assert (a.covs is None) is (b.covs is None)
    none = np.zeros(0)
    np.testing.assert_array_equal(none if a.covs is None else a.covs, none if b.covs is None else b.covs)


def _inputs() -> dict[str, object]:
    """``X0_PAPER`` as many kinds of state: each must give the same prediction."""
    strided = np.zeros(8)
    strided[::2] = X0_PAPER
    read_only = X0_PAPER.copy()
    read_only.flags.writeable = False
    return {
        "float64": X0_PAPER.copy(),
        "list": list(X0_PAPER),
        "tuple": tuple(X0_PAPER),
        "strided view": strided[::2],
        "read-only": read_only,
        "float32": X0_PAPER.astype(np.float32).astype(np.float64).astype(np.float32),
        "big-endian": X0_PAPER.astype(">f8"),
        "row of a 2-D array": np.array([X0_PAPER, X0_PAPER])[1],
    }


@pytest.mark.parametrize("full_cov", [False, True])
@pytest.mark.parametrize("kind", list(_inputs()))
def test_every_input_kind_gives_the_general_paths_arrays(paper_graph, kind, full_cov, monkeypatch):
    lqr = LQRPredictor(paper_graph, backend="numba")
    state = _inputs()[kind]
    expected = _general(lqr, np.asarray(state, dtype=float), 80, full_cov)
    before = np.array(state, dtype=float, copy=True)

    def general_path(*args, **kwargs):
        raise AssertionError("the prepared path took the general one")

    monkeypatch.setattr(lqr_module.LQRPredictor, "_compiled", general_path)
    first = lqr.predict_arrays(state, horizon=80, full_cov=full_cov)
    second = lqr.predict_arrays(state, horizon=80, full_cov=full_cov)
    _assert_equal(first, expected)
    _assert_equal(second, expected)
    np.testing.assert_array_equal(np.asarray(state, dtype=float), before)  # the state is only read
    for field in FIELDS:
        assert not np.shares_memory(getattr(first, field), getattr(second, field))
        assert not np.shares_memory(getattr(first, field), np.asarray(state))


def test_a_result_is_not_overwritten_by_later_calls(paper_graph):
    lqr = LQRPredictor(paper_graph, backend="numba")
    a = lqr.predict_arrays(X0_PAPER, horizon=120)
    kept = {f: getattr(a, f).copy() for f in FIELDS}
    for dy in np.linspace(-3.0, 3.0, 7):  # other states, other trees
        lqr.predict_arrays(X0_PAPER + [0.0, dy, 0.1, 0.0], horizon=120)
        lqr.predict(X0_PAPER + [0.0, dy, 0.0, 0.0], horizon=120)
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(a, field), kept[field])


@pytest.mark.parametrize("full_cov", [1, np.True_, 0, np.False_, "yes", None])
def test_truthy_and_falsy_full_cov_mean_what_bool_says(paper_graph, full_cov):
    lqr = LQRPredictor(paper_graph, backend="numba")
    lqr.predict_arrays(X0_PAPER, horizon=40)  # prepared
    got = lqr.predict_arrays(X0_PAPER, horizon=40, full_cov=full_cov)
    _assert_equal(got, _general(lqr, X0_PAPER, 40, bool(full_cov)))


def test_a_pickled_predictor_prepares_its_hot_path_again(paper_graph):
    lqr = LQRPredictor(paper_graph, backend="numba")
    expected = lqr.predict_arrays(X0_PAPER, horizon=60)
    assert 60 in lqr._hot[0]
    copy = pickle.loads(pickle.dumps(lqr))
    assert not copy._hot[0] and not copy._hot[1]
    _assert_equal(copy.predict_arrays(X0_PAPER, horizon=60), expected)
    assert 60 in copy._hot[0] and 60 in copy._hot[1]
    _assert_equal(copy.predict_arrays(X0_PAPER, horizon=60), expected)
    assert 60 in lqr._hot[0]  # pickling leaves the original prepared


def test_bad_input_still_raises_on_the_prepared_path(paper_graph):
    lqr = LQRPredictor(paper_graph, backend="numba")
    lqr.predict_arrays(X0_PAPER, horizon=30)
    lqr.predict_arrays(X0_PAPER, horizon=30, full_cov=True)
    cases = (
        (np.array([-3.5, np.nan, 1.0, 1.5]), InputError, "state"),
        (np.array([-3.5, np.inf, 1.0, 1.5]), InputError, "state"),
        (np.array([1.0, 2.0, 3.0]), InputError, r"\(4,\)"),
        (np.zeros((1, 4)), InputError, r"\(4,\)"),
        (np.zeros((2, 2)), InputError, r"\(4,\)"),
        (np.array([30.0, 30.0, 1.0, 0.0]), MapError, "strip"),
        ("abcd", InputError, "state"),
    )
    for state, error, match in cases:
        for full_cov in (False, True):
            with pytest.raises(error, match=match):
                lqr.predict_arrays(state, horizon=30, full_cov=full_cov)
        with pytest.raises(error, match=match.replace(r"\(4,\)", "shape")):
            lqr.predict(state, horizon=30)


def test_stepping_turns_the_prepared_path_off(paper_graph):
    lqr = LQRPredictor(paper_graph, backend="numba")
    fast = lqr.predict_arrays(X0_PAPER, horizon=50, full_cov=True)
    lqr._stepwise = True
    assert not lqr._hot[0] and not lqr._hot[1]
    stepped = lqr.predict_arrays(X0_PAPER, horizon=50, full_cov=True)
    np.testing.assert_allclose(stepped.means, fast.means, rtol=0, atol=1e-9)
    assert not lqr._hot[0]
