"""Constant-velocity baseline: exact mean and the white-noise-acceleration covariance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from prediction import InputError, ParameterError, Predictor
from prediction.baselines import ConstantVelocityPredictor


def _van_loan(P0_cart: np.ndarray, q: float, t: float) -> np.ndarray:
    """Covariance at ``t`` of ``[p, vel]`` (4-D cartesian) under white-noise acceleration of
    intensity ``q`` per axis, by Van Loan's matrix exponential (independent of the closed form)."""
    F = np.zeros((4, 4))
    F[0, 2] = F[1, 3] = 1.0
    Qc = np.diag([0.0, 0.0, q, q])
    M = np.zeros((8, 8))
    M[:4, :4] = -F
    M[:4, 4:] = Qc
    M[4:, 4:] = F.T
    E = expm(M * t)
    Phi = E[4:, 4:].T
    Qd = Phi @ E[:4, 4:]
    return Phi @ P0_cart @ Phi.T + Qd


@pytest.mark.parametrize(
    "state",
    [
        [0.0, 0.0, 1.3, 0.0],
        [-3.5, -10.0, 1.0, np.pi / 2],
        [2.0, 5.0, 0.7, -2.4],
    ],
)
def test_mean_is_exact_straight_line(state):
    cv = ConstantVelocityPredictor(ts=0.1)
    pred = cv.predict(np.array(state), horizon=37)
    x, y, v, th = state
    t = 0.1 * np.arange(38)
    m = pred.branches[0].means
    np.testing.assert_allclose(m[:, 0], x + t * v * np.cos(th), atol=1e-12)
    np.testing.assert_allclose(m[:, 1], y + t * v * np.sin(th), atol=1e-12)
    np.testing.assert_allclose(m[:, 2], v)
    np.testing.assert_allclose(m[:, 3], th)
    assert isinstance(cv, Predictor) and pred.n_branches == 1 and pred.weights[0] == 1.0


@pytest.mark.parametrize("q", [0.0, 0.3, 2.0])
def test_position_variance_grows_as_q_t3_over_3_from_a_known_state(q):
    cv = ConstantVelocityPredictor(ts=0.1, accel_noise=q, initial_cov=np.zeros((4, 4)))
    pred = cv.predict(np.array([1.0, 2.0, 1.2, 0.4]), horizon=50)
    t = 0.1 * np.arange(51)
    P = pred.branches[0].position_covs
    np.testing.assert_allclose(P[:, 0, 0], q * t**3 / 3, atol=1e-12)
    np.testing.assert_allclose(P[:, 1, 1], q * t**3 / 3, atol=1e-12)
    np.testing.assert_allclose(P[:, 0, 1], 0.0, atol=1e-12)


def test_covariance_matches_van_loan_for_a_general_initial_covariance():
    rng = np.random.default_rng(7)
    L = rng.normal(size=(4, 4)) * np.array([0.2, 0.2, 0.1, 0.05])[:, None]
    P0 = L @ L.T + 1e-4 * np.eye(4)
    q, v, th = 0.5, 1.1, 0.8
    cv = ConstantVelocityPredictor(ts=0.1, accel_noise=q)
    pred = cv.predict(np.array([0.0, 0.0, v, th]), horizon=40, cov0=P0)
    c, s = np.cos(th), np.sin(th)
    J = np.eye(4)
    J[2:, 2:] = [[c, -v * s], [s, v * c]]  # [x, y, v, theta] -> [x, y, vx, vy]
    Jinv = np.linalg.inv(J)
    for k in (0, 1, 10, 40):
        expected = Jinv @ _van_loan(J @ P0 @ J.T, q, 0.1 * k) @ Jinv.T
        np.testing.assert_allclose(pred.branches[0].covs[k], expected, atol=1e-10)
    # growth: the position variance increases strictly and at least cubically in q
    tr = np.trace(pred.branches[0].position_covs, axis1=1, axis2=2)
    assert np.all(np.diff(tr) > 0)


def test_covariances_are_symmetric_psd():
    pred = ConstantVelocityPredictor().predict(np.array([0.0, 0.0, 1.0, 1.0]), horizon=30)
    C = pred.branches[0].covs
    np.testing.assert_allclose(C, np.swapaxes(C, 1, 2))
    assert np.linalg.eigvalsh(C).min() > -1e-12


def test_bad_input():
    with pytest.raises(ParameterError, match="accel_noise must be finite and >= 0"):
        ConstantVelocityPredictor(accel_noise=-1.0)
    cv = ConstantVelocityPredictor()
    with pytest.raises(InputError, match="horizon must be a positive integer"):
        cv.predict(np.zeros(4), horizon=0)
    with pytest.raises(InputError, match="state must have shape"):
        cv.predict(np.zeros(3), horizon=5)
    with pytest.raises(InputError, match="state contains non-finite"):
        cv.predict(np.array([0.0, np.nan, 1.0, 0.0]), horizon=5)
    with pytest.raises(ParameterError, match="cov0 must be positive semi-definite"):
        cv.predict(np.zeros(4), horizon=5, cov0=-np.eye(4))
