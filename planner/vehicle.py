"""Kinematic bicycle ego model: one definition, a numpy step and a CasADi function.

State ``x = [px, py, psi, v]`` (position [m], heading [rad], speed [m/s]), input
``u = [a, delta]`` (acceleration [m/s^2], front steering angle [rad]). The model is
highway-env's ``Vehicle``: slip angle ``beta = atan(lr / (lf + lr) * tan(delta))`` about the
body centre, ``psi_dot = v sin(beta) / lr``. It is discretised with one RK4 step of ``dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from prediction.errors import ParameterError
from prediction.validation import check_positive, check_shape

NX = 4
NU = 2


@dataclass(frozen=True)
class VehicleParams:
    """Geometry and actuator limits of the ego car (defaults: highway-env's ego).

    Attributes
    ----------
    length, width : float
        Body size [m] (highway-env ``Vehicle.LENGTH = 5``, ``WIDTH = 2``).
    lf, lr : float
        Distance from the centre to the front / rear axle [m] (``LENGTH / 2`` each).
    accel_max : float
        Largest acceleration [m/s^2].
    brake_max : float
        Largest deceleration, positive [m/s^2] (highway-env's action range is +-5).
    steer_max : float
        Largest steering angle magnitude [rad].
    steer_rate_max : float
        Largest steering rate magnitude [rad/s].
    v_max : float
        Speed limit [m/s]; speed is kept in ``[0, v_max]``.
    """

    length: float = 5.0
    width: float = 2.0
    lf: float = 2.5
    lr: float = 2.5
    accel_max: float = 3.0
    brake_max: float = 5.0
    steer_max: float = math.pi / 4
    steer_rate_max: float = 1.0
    v_max: float = 15.0

    def __post_init__(self) -> None:
        for name in (
            "length",
            "width",
            "lf",
            "lr",
            "accel_max",
            "brake_max",
            "steer_max",
            "steer_rate_max",
            "v_max",
        ):
            check_positive(f"VehicleParams.{name}", getattr(self, name))
        if self.steer_max >= math.pi / 2:
            raise ParameterError(f"VehicleParams.steer_max must be below pi/2 rad, got {self.steer_max!r}")

    def disc_offsets(self, n_discs: int) -> np.ndarray:
        """Longitudinal offsets [m] of ``n_discs`` equal discs covering the body rectangle."""
        if int(n_discs) != n_discs or n_discs < 1:
            raise ParameterError(f"n_discs must be a positive integer, got {n_discs!r}")
        seg = self.length / n_discs
        return -0.5 * self.length + seg * (np.arange(n_discs) + 0.5)

    def disc_radius(self, n_discs: int) -> float:
        """Radius [m] of each of ``n_discs`` discs so that together they cover the body."""
        self.disc_offsets(n_discs)
        return float(math.hypot(0.5 * self.length / n_discs, 0.5 * self.width))


_NP = SimpleNamespace(sin=np.sin, cos=np.cos, tan=np.tan, atan=np.arctan, stack=lambda xs: np.array(xs))
_CA = SimpleNamespace(sin=ca.sin, cos=ca.cos, tan=ca.tan, atan=ca.atan, stack=lambda xs: ca.vertcat(*xs))


def bicycle_rhs(x: Any, u: Any, params: VehicleParams, m: SimpleNamespace) -> Any:
    """Continuous-time kinematic bicycle ``x_dot = f(x, u)`` for a math backend ``m``.

    This is the single definition used by both :func:`step` (numpy) and
    :func:`casadi_step` (CasADi): ``m`` supplies ``sin, cos, tan, atan, stack``.
    """
    psi, v = x[2], x[3]
    a, delta = u[0], u[1]
    beta = m.atan(params.lr / (params.lf + params.lr) * m.tan(delta))
    return m.stack([v * m.cos(psi + beta), v * m.sin(psi + beta), v * m.sin(beta) / params.lr, a])


def _rk4(x: Any, u: Any, dt: float, params: VehicleParams, m: SimpleNamespace) -> Any:
    k1 = bicycle_rhs(x, u, params, m)
    k2 = bicycle_rhs(x + 0.5 * dt * k1, u, params, m)
    k3 = bicycle_rhs(x + 0.5 * dt * k2, u, params, m)
    k4 = bicycle_rhs(x + dt * k3, u, params, m)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def step(x: np.ndarray, u: np.ndarray, dt: float, params: VehicleParams | None = None) -> np.ndarray:
    """One RK4 step of the bicycle in numpy.

    Parameters
    ----------
    x : ndarray, shape (4,)
        ``[px, py, psi, v]`` in [m, m, rad, m/s].
    u : ndarray, shape (2,)
        ``[a, delta]`` in [m/s^2, rad]; not clipped (limits are the planner's job).
    dt : float
        Step [s].
    """
    params = params or VehicleParams()
    x = check_shape("x", x, (NX,))
    u = check_shape("u", u, (NU,))
    return _rk4(x, u, float(dt), params, _NP)


def rollout(
    x0: np.ndarray, controls: np.ndarray, dt: float, params: VehicleParams | None = None
) -> np.ndarray:
    """States ``(K+1, 4)`` from ``x0`` under ``controls`` ``(K, 2)`` (numpy RK4)."""
    params = params or VehicleParams()
    controls = check_shape("controls", controls, (None, NU))
    xs = np.empty((controls.shape[0] + 1, NX))
    xs[0] = check_shape("x0", x0, (NX,))
    for k, u in enumerate(controls):
        xs[k + 1] = _rk4(xs[k], u, float(dt), params, _NP)
    return xs


def casadi_step(dt: float, params: VehicleParams | None = None) -> ca.Function:
    """CasADi function ``F(x, u) -> x_next`` (one RK4 step of ``dt`` [s]), from the same rhs."""
    params = params or VehicleParams()
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    return ca.Function("bicycle_rk4", [x, u], [_rk4(x, u, float(dt), params, _CA)], ["x", "u"], ["x_next"])


def disc_centers(states: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Disc centres ``(K, n_discs, 2)`` [m] of states ``(K, 4)``."""
    states = np.atleast_2d(states)
    heading = np.stack([np.cos(states[:, 2]), np.sin(states[:, 2])], axis=-1)
    return states[:, None, :2] + offsets[None, :, None] * heading[:, None, :]
