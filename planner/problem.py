"""The optimal control problem of one stage as CasADi functions: dynamics, cost, constraints.

Stage ``k`` holds the dynamics ``z_{k+1} = F(z_k, u_k)``, the steering-rate limit and the soft
constraints on the state of step ``k + 1``:

- obstacle slots ``j`` and discs ``i``: ``(p_i - c_j)^T E_j (p_i - c_j) - 1 + s_obs >= 0``;
- road corridor: ``-right - s_road <= e_lat <= left + s_road``;
- stop condition ``v^2 <= 2 b (s_stop - s + s_road)``: the car can always stop before
  ``s_stop`` (the path end, a stop line) with deceleration ``b``; at the last step this is
  the terminal condition: the plan ends in a state from which the car can still stop.

The cost is a sum of squares (lateral and heading error to the path tangent at each step's
reference point, speed error along the path, inputs, input rates, slacks) plus the L1 slack
penalty, so a Gauss-Newton Hessian is exact for the least-squares part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner.config import CostWeights, MPCConfig
from planner.layout import N_INPUT, N_REF, N_SLOT, NZ
from planner.vehicle import _CA, NU, NX, _rk4


@dataclass(frozen=True)
class StageModel:
    """CasADi functions of one stage.

    Attributes
    ----------
    f_next : casadi.Function
        ``(z, u) -> z_next``: one RK4 step, the applied input becoming the previous input.
    path_g : casadi.Function
        ``(xn, z, u, pref, pobs, pglob) -> g``: the steering-rate change of stage ``z, u`` and
        the soft constraints on the next state ``xn`` (``pref``: reference of that step;
        ``pobs``: its slots ``cx, cy, E11, E12, E22``; ``pglob``: corridor left, right [m],
        ``s_stop`` [m]).
    r_stage, r_term : casadi.Function
        Least-squares residuals ``(z, u, pref)`` and ``(z, pref)`` (terminal).
    """

    f_next: ca.Function
    path_g: ca.Function
    r_stage: ca.Function
    r_term: ca.Function


def lat_lon(x: ca.SX, r: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Lateral offset [m] of the position ``x[:2]`` from the tangent of reference ``r`` and
    its arc length [m] along it."""
    dx, dy = x[0] - r[0], x[1] - r[1]
    cs, sn = ca.cos(r[2]), ca.sin(r[2])
    return -sn * dx + cs * dy, cs * dx + sn * dy + r[4]


def state_residuals(z: ca.SX, pref: ca.SX, lat: ca.SX, wts: CostWeights) -> ca.SX:
    """Weighted lateral and heading error and the error of the speed *along the path* (the
    progress rate: driving fast across the path earns nothing)."""
    sq = math.sqrt
    return ca.vertcat(
        sq(wts.lateral) * lat,
        sq(wts.heading) * (z[2] - pref[2]),
        sq(wts.speed) * (z[3] * ca.cos(z[2] - pref[2]) - pref[3]),
    )


def input_residuals(z: ca.SX, u: ca.SX, wts: CostWeights, dt: float) -> ca.SX:
    """Weighted inputs, input rates (against the previous input in ``z[4:]``) and slacks
    (a unit quadratic regulariser)."""
    sq = math.sqrt
    return ca.vertcat(
        sq(wts.accel) * u[0],
        sq(wts.steer) * u[1],
        sq(wts.accel_rate) * (u[0] - z[4]) / dt,
        sq(wts.steer_rate) * (u[1] - z[5]) / dt,
        u[NU:],
    )


def obstacle_rows(xn: ca.SX, pobs: ca.SX, s_obs: ca.SX, offsets: np.ndarray, n_slots: int) -> list[ca.SX]:
    """``(p_i - c_j)^T E_j (p_i - c_j) - 1 + s_obs`` for every slot ``j`` and disc ``i`` at
    offset ``offsets[i]`` [m] along the heading of ``xn``."""
    rows = []
    for j in range(n_slots):
        cx, cy, e11, e12, e22 = (pobs[N_SLOT * j + i] for i in range(N_SLOT))
        for off in offsets:
            px = xn[0] + off * ca.cos(xn[2]) - cx
            py = xn[1] + off * ca.sin(xn[2]) - cy
            rows.append(e11 * px * px + 2 * e12 * px * py + e22 * py * py - 1 + s_obs)
    return rows


def road_rows(
    xn: ca.SX, lat: ca.SX, lon: ca.SX, pglob: ca.SX, s_road: ca.SX, terminal_brake: float
) -> list[ca.SX]:
    """Corridor left, corridor right and the stop condition [m], each ``>= 0`` when met."""
    return [
        pglob[0] + s_road - lat,
        lat + pglob[1] + s_road,
        pglob[2] - lon + s_road - xn[3] ** 2 / (2 * terminal_brake),
    ]


def path_constraints(config: MPCConfig, offsets: np.ndarray, z: ca.SX, u: ca.SX) -> ca.Function:
    """``(xn, z, u, pref, pobs, pglob) -> [rate, ellipses, corridor, stop]`` (see
    :attr:`StageModel.path_g`)."""
    xn = ca.SX.sym("xn", NX)
    pref = ca.SX.sym("pref", N_REF)
    pobs = ca.SX.sym("pobs", N_SLOT * config.n_slots)
    pglob = ca.SX.sym("pglob", 3)
    lat, lon = lat_lon(xn, pref)
    s_obs, s_road = u[NU], u[NU + 1]
    g_obs = obstacle_rows(xn, pobs, s_obs, offsets, config.n_slots)
    g = ca.vertcat(u[1] - z[5], *g_obs, *road_rows(xn, lat, lon, pglob, s_road, config.terminal_brake))
    return ca.Function("path_g", [xn, z, u, pref, pobs, pglob], [g])


def stage_model(config: MPCConfig, offsets: np.ndarray) -> StageModel:
    """Dynamics, path constraints and least-squares residuals of one stage.

    Parameters
    ----------
    config : MPCConfig
    offsets : ndarray
        Longitudinal offsets [m] of the ego discs.
    """
    c, wts = config, config.weights
    z = ca.SX.sym("z", NZ)
    u = ca.SX.sym("u", N_INPUT)
    pref = ca.SX.sym("pref", N_REF)  # reference at the step of the state considered
    z_next = ca.vertcat(_rk4(z[:NX], u[:NU], c.dt, c.vehicle, _CA), u[:NU])
    lat, _ = lat_lon(z, pref)
    r_state = state_residuals(z, pref, lat, wts)
    r_input = input_residuals(z, u, wts, c.dt)
    return StageModel(
        f_next=ca.Function("z_next", [z, u], [z_next]),
        path_g=path_constraints(c, offsets, z, u),
        r_stage=ca.Function("r_stage", [z, u, pref], [ca.vertcat(r_state, r_input)]),
        r_term=ca.Function("r_term", [z, pref], [math.sqrt(wts.terminal) * r_state]),
    )
