"""Safe-stop fallback: brake hard along the last feasible path.

Used by :meth:`planner.MPCPlanner.solve` whenever it cannot return a plan that satisfies its
constraints: the solver fails, the plan enters an obstacle ellipse, leaves the corridor, cannot
stop before the stop line or exceeds a bound by more than the config's tolerances, the car
faces against its path, or an input is not finite (the result is flagged ``used_fallback``
and its ``status`` says which). The steering follows the last feasible plan *by distance
travelled* (the car is slower than planned, so it must steer where the plan steered, not
when), within the steering limits.
"""

from __future__ import annotations

import numpy as np

from planner.vehicle import _NP, VehicleParams, _rk4


def braking_plan(
    x0: np.ndarray,
    horizon: int,
    dt: float,
    params: VehicleParams,
    *,
    last_states: np.ndarray | None = None,
    last_controls: np.ndarray | None = None,
    steer_prev: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """States ``(N+1, 4)`` and controls ``(N, 2)`` of a maximal-braking stop.

    Parameters
    ----------
    x0 : ndarray, shape (4,)
        Current state ``[px, py, psi, v]``.
    horizon, dt : int, float
        Number of steps and step [s].
    params : VehicleParams
    last_states, last_controls : ndarray or None
        The last feasible plan; its steering is replayed by arc length. Without it the
        steering returns to zero at the steering-rate limit.
    steer_prev : float
        Steering angle applied at the previous step [rad].
    """
    xs = np.empty((horizon + 1, 4))
    us = np.zeros((horizon, 2))
    xs[0] = x0
    if last_states is not None and last_controls is not None:
        seg = np.hypot(*np.diff(last_states[:, :2], axis=0).T)
        s_plan = np.concatenate([[0.0], np.cumsum(seg)])[:-1]
        steer_plan = last_controls[:, 1]
    else:
        s_plan, steer_plan = np.array([0.0]), np.array([0.0])
    max_rate = params.steer_rate_max * dt
    travelled = 0.0
    delta = float(steer_prev)
    for k in range(horizon):
        v = max(float(xs[k, 3]), 0.0)
        a = -min(params.brake_max, v / dt)  # stop exactly, never reverse
        target = float(np.interp(travelled, s_plan, steer_plan))
        delta = float(np.clip(target, delta - max_rate, delta + max_rate))
        delta = float(np.clip(delta, -params.steer_max, params.steer_max))
        us[k] = (a, delta)
        xs[k + 1] = _rk4(xs[k], us[k], dt, params, _NP)
        xs[k + 1, 3] = max(xs[k + 1, 3], 0.0)
        travelled += float(np.hypot(*(xs[k + 1, :2] - xs[k, :2])))
    return xs, us
