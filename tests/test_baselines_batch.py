"""Batch prediction of the constant-velocity baseline, and the evaluation's batch calls."""

from __future__ import annotations

import numpy as np
import pytest

import prediction.imm.modes as modes
from prediction import BatchPredictor, InputError, ParameterError, as_batch_predictor
from prediction.baselines import ConstantVelocityPredictor
from prediction.evaluation.runner import predict_batch

_RNG = np.random.default_rng(3)
STATES = np.column_stack(
    [_RNG.uniform(-10, 10, 7), _RNG.uniform(-10, 10, 7), _RNG.uniform(0, 2, 7), _RNG.uniform(-3, 3, 7)]
)


def _covs(n: int) -> np.ndarray:
    a = _RNG.normal(size=(n, 4, 4)) * 0.1
    return a @ np.swapaxes(a, 1, 2) + 1e-3 * np.eye(4)


def _assert_identical(a, b) -> None:
    assert a.ts == b.ts and a.horizon == b.horizon and a.n_branches == b.n_branches == 1
    (x,), (y,) = a.branches, b.branches
    assert x.edges == y.edges and x.switch_steps == y.switch_steps and x.weight == y.weight
    np.testing.assert_array_equal(x.means, y.means)
    np.testing.assert_array_equal(x.covs, y.covs)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("cov0", ["default", "shared", "per-state"])
def test_predict_many_equals_predict_per_state(compiled, cov0, monkeypatch):
    if not compiled:
        monkeypatch.setattr(modes, "HAVE_NUMBA", False)
    cv = ConstantVelocityPredictor(ts=0.1, accel_noise=0.4)
    covs = {"default": None, "shared": _covs(1)[0], "per-state": _covs(len(STATES))}[cov0]
    preds = cv.predict_many(STATES, horizon=45, cov0=covs)
    assert len(preds) == len(STATES)
    for i, p in enumerate(preds):
        c = None if covs is None else covs if covs.ndim == 2 else covs[i]
        _assert_identical(p, cv.predict(STATES[i], horizon=45, cov0=c))


def test_predict_many_checks_its_input():
    cv = ConstantVelocityPredictor()
    assert cv.predict_many(np.zeros((0, 4)), horizon=10) == []
    assert isinstance(cv, BatchPredictor) and as_batch_predictor(cv) is cv
    bad = STATES.copy()
    bad[2, 1] = np.nan
    for kwargs, error, match in (
        ({"states": STATES[:, :3]}, InputError, "states"),
        ({"states": bad}, InputError, r"state\[2\]"),
        ({"states": STATES, "horizon": 0}, InputError, "horizon"),
        ({"states": STATES, "cov0": np.ones((2, 4, 4))}, InputError, "cov0"),
        ({"states": STATES, "cov0": -np.eye(4)}, ParameterError, "cov0"),
    ):
        with pytest.raises(error, match=match):
            cv.predict_many(**({"horizon": 10} | kwargs))


class _PlainCV:
    """A predictor with ``predict`` only (and a ``history`` keyword that changes nothing)."""

    def __init__(self, history: bool) -> None:
        self.cv = ConstantVelocityPredictor()
        self.name, self.ts = "plain", self.cv.ts
        self.seen: list[object] = []
        if history:
            self.predict = self._predict_with_history  # type: ignore[method-assign]

    def predict(self, state, *, horizon, cov0=None):
        self.seen.append(None)
        return self.cv.predict(state, horizon=horizon, cov0=cov0)

    def _predict_with_history(self, state, *, horizon, cov0=None, history=None):
        self.seen.append(history)
        return self.cv.predict(state, horizon=horizon, cov0=cov0)


@pytest.mark.parametrize("history", [False, True])
def test_the_evaluation_batches_through_as_batch_predictor(history):
    histories = [np.full((3, 2), float(i)) for i in range(len(STATES))]
    cv = ConstantVelocityPredictor()
    expected = [cv.predict(s, horizon=20) for s in STATES]
    for predictor in (cv, _PlainCV(history)):
        got = predict_batch(predictor, STATES, 20, histories)
        assert len(got) == len(expected)
        for a, b in zip(got, expected, strict=True):
            _assert_identical(a, b)
    plain = _PlainCV(history)
    predict_batch(plain, STATES, 20, histories)
    passed = histories if history else [None] * len(STATES)
    assert len(plain.seen) == len(STATES)
    assert all(np.array_equal(h, e) for h, e in zip(plain.seen, passed, strict=True))
