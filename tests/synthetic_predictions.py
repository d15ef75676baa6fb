"""Hand-made predictions for the planner tests (no predictor needed).

A constant-velocity pedestrian with an isotropic position covariance growing linearly in
time, in the :class:`prediction.contract.Prediction` format.
"""

from __future__ import annotations

import math

import numpy as np

from prediction.contract import Branch, Prediction
from prediction.validation import check_positive


def constant_velocity_prediction(
    position: tuple[float, float],
    velocity: tuple[float, float],
    *,
    horizon: int = 40,
    ts: float = 0.1,
    sigma0: float = 0.1,
    sigma_rate: float = 0.15,
) -> Prediction:
    """One-branch prediction of a pedestrian walking at constant velocity.

    Parameters
    ----------
    position : (float, float)
        Initial position [m].
    velocity : (float, float)
        Velocity [m/s].
    horizon : int
        Steps ``H``.
    ts : float
        Step [s].
    sigma0 : float
        Initial position standard deviation [m].
    sigma_rate : float
        Growth of the standard deviation [m/s] (``sigma(t) = sigma0 + sigma_rate t``).
    """
    check_positive("ts", ts)
    check_positive("sigma0", sigma0)
    check_positive("sigma_rate", sigma_rate, allow_zero=True)
    t = ts * np.arange(horizon + 1)
    p = np.asarray(position, float)[None] + np.asarray(velocity, float)[None] * t[:, None]
    speed = math.hypot(*velocity)
    theta = math.atan2(velocity[1], velocity[0])
    means = np.column_stack([p, np.full(horizon + 1, speed), np.full(horizon + 1, theta)])
    sig = sigma0 + sigma_rate * t
    covs = np.zeros((horizon + 1, 4, 4))
    covs[:, 0, 0] = covs[:, 1, 1] = sig**2
    covs[:, 2, 2] = 0.05
    covs[:, 3, 3] = 0.05
    return Prediction(ts=ts, horizon=horizon, branches=(Branch(("cv",), means, covs),))
