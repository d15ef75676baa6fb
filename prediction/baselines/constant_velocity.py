"""Constant-velocity predictor with white-noise-acceleration covariance.

The mean moves on a straight line at the current velocity ``v [cos theta, sin theta]``; the
covariance of position and velocity follows the continuous white-noise-acceleration model with
intensity ``accel_noise`` [m^2/s^3] per axis, whose closed form at time ``t`` is

``P_pp(t) = P_pp + t (P_pv + P_vp) + t^2 P_vv + q t^3 / 3 I``,
``P_pv(t) = P_pv + t P_vv + q t^2 / 2 I``, ``P_vv(t) = P_vv + q t I``.

A strong, standard baseline (Schoeller et al., "What the constant velocity model can teach us
about pedestrian motion prediction", RA-L 2020).
"""

from __future__ import annotations

import numpy as np

from prediction.contract import Branch, Prediction
from prediction.validation import check_finite, check_positive, check_psd, check_shape, check_state


class ConstantVelocityPredictor:
    """Constant-velocity prediction, one branch.

    Parameters
    ----------
    ts : float
        Sampling time [s].
    accel_noise : float
        White-noise acceleration intensity ``q`` [m^2/s^3] per axis.
    initial_cov : ndarray (4, 4) or None
        Default covariance of the state ``[x, y, v, theta]`` (None: 0.05 m, 0.1 m/s, 5 deg std).
    name : str
    """

    def __init__(
        self,
        ts: float = 0.1,
        accel_noise: float = 0.3,
        *,
        initial_cov: np.ndarray | None = None,
        name: str = "cv",
    ) -> None:
        self.ts = check_positive("ts", ts)
        self.accel_noise = check_positive("accel_noise", accel_noise, allow_zero=True)
        if initial_cov is None:
            initial_cov = np.diag([0.05**2, 0.05**2, 0.1**2, np.deg2rad(5.0) ** 2])
        self.initial_cov = check_psd("initial_cov", check_shape("initial_cov", initial_cov, (4, 4)))
        self.name = name

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None) -> Prediction:
        """Predict ``horizon`` steps from ``state = [x, y, v, theta]`` (see class docstring)."""
        from prediction.lqr import _check_horizon

        horizon = _check_horizon(horizon)
        x = check_state("state", state)
        P0 = (
            self.initial_cov
            if cov0 is None
            else check_psd("cov0", check_finite("cov0", check_shape("cov0", cov0, (4, 4))))
        )
        from prediction.imm.modes import free_moments  # the one implementation of the maths

        means, covs = free_moments(x[None], P0[None], self.accel_noise, self.ts, horizon)
        means, covs = means[0], covs[0]
        return Prediction(self.ts, horizon, (Branch((), means, covs, (), 1.0),))

    def predict_many(
        self, states: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None
    ) -> list[Prediction]:
        """:meth:`predict` of every row of ``states``, in one vectorised computation (the same
        predictions, value for value).

        Parameters
        ----------
        states : array_like (n, 4)
            ``[x, y, v, theta]`` per pedestrian [m, m, m/s, rad].
        horizon : int
            Number of steps of ``ts`` (>= 1).
        cov0 : array_like (n, 4, 4) or (4, 4), optional
            Covariances of the states (default: ``initial_cov``).

        Returns
        -------
        list of Prediction
            One single-branch prediction per row.

        Raises
        ------
        InputError
            Wrong shape or non-finite ``states`` / ``cov0``, bad ``horizon``.
        ParameterError
            A ``cov0`` not symmetric positive semi-definite.
        """
        from prediction.lqr import _check_horizon

        horizon = _check_horizon(horizon)
        x = check_shape("states", states, (None, 4))
        for i in range(x.shape[0]):
            check_state(f"state[{i}]" if x.shape[0] > 1 else "state", x[i])
        if x.shape[0] == 0:
            return []
        P0 = self._batch_cov0(cov0, x.shape[0])
        from prediction.imm.modes import free_moments

        means, covs = free_moments(x, P0, self.accel_noise, self.ts, horizon)
        return [
            Prediction(self.ts, horizon, (Branch((), m, c, (), 1.0),))
            for m, c in zip(means, covs, strict=True)
        ]

    def _batch_cov0(self, cov0: np.ndarray | None, n: int) -> np.ndarray:
        """``cov0`` as ``(n, 4, 4)`` (default ``initial_cov``), each finite, symmetric PSD."""
        if cov0 is None:
            return np.broadcast_to(self.initial_cov, (n, 4, 4))
        c = check_finite("cov0", cov0)
        if c.shape == (4, 4):
            return np.broadcast_to(check_psd("cov0", c), (n, 4, 4))
        c = check_shape("cov0", c, (n, 4, 4))
        for ci in c:
            check_psd("cov0", ci)
        return c

    def __repr__(self) -> str:
        return f"ConstantVelocityPredictor(ts={self.ts}, accel_noise={self.accel_noise})"
