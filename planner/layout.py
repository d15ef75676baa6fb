"""Where each variable, parameter and constraint row of the MPC problem sits.

Decision variables are in stage order ``w = [z_0, u_0, z_1, u_1, ..., z_{N-1}, u_{N-1}, z_N]``
with the augmented state ``z = [px, py, psi, v, a_prev, delta_prev]`` and the stage input
``u = [a, delta, s_obs, s_road]``. The parameter vector is ``p = [z0 (6), reference (N+1, 5),
slots (N, n_slots, 5), corridor left, corridor right, s_stop]`` with the per-step reference
``[x, y, psi, v, s]`` and per slot ``[cx, cy, E11, E12, E22]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.vehicle import NU, NX, VehicleParams

NZ = NX + NU  # augmented state
N_REF = 5  # per-step reference: x, y, psi, v, s
N_SLOT = 5  # per slot: cx, cy, E11, E12, E22
N_GLOBAL = 3  # corridor left, corridor right, s_stop
N_INPUT = NU + 2  # inputs, obstacle slack, road slack


@dataclass(frozen=True)
class Layout:
    """Index arrays and sizes of one problem (horizon ``N``, ``n_slots``, ``n_discs``).

    Attributes
    ----------
    horizon, n_slots, n_discs : int
    stride : int
        Variables per stage, ``NZ + N_INPUT``.
    n_w : int
        Number of decision variables.
    z_idx : ndarray, shape (N+1, NZ)
        Positions of ``z_k`` in ``w``.
    u_idx : ndarray, shape (N, N_INPUT)
        Positions of ``u_k`` in ``w``.
    speed_idx : ndarray, shape (N,)
        Positions of the speeds of steps ``1..N``.
    off_ref, off_obs : int
        Offsets of the reference and slot blocks in ``p``.
    n_params : int
        Length of ``p``.
    n_path : int
        Path-constraint rows per stage: steering rate, ellipses, corridor (2), stop.
    """

    horizon: int
    n_slots: int
    n_discs: int
    stride: int = field(init=False)
    n_w: int = field(init=False)
    z_idx: np.ndarray = field(init=False, repr=False)
    u_idx: np.ndarray = field(init=False, repr=False)
    speed_idx: np.ndarray = field(init=False, repr=False)
    off_ref: int = field(init=False)
    off_obs: int = field(init=False)
    n_params: int = field(init=False)
    n_path: int = field(init=False)

    def __post_init__(self) -> None:
        N, stride = self.horizon, NZ + N_INPUT
        z_idx = np.array([k * stride + np.arange(NZ) for k in range(N + 1)])
        u_idx = np.array([k * stride + NZ + np.arange(N_INPUT) for k in range(N)])
        off_obs = NZ + (N + 1) * N_REF
        values = {
            "stride": stride,
            "n_w": N * stride + NZ,
            "z_idx": z_idx,
            "u_idx": u_idx,
            "speed_idx": z_idx[1:, 3],
            "off_ref": NZ,
            "off_obs": off_obs,
            "n_params": off_obs + N * N_SLOT * self.n_slots + N_GLOBAL,
            "n_path": 1 + self.n_slots * self.n_discs + 3,
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def slot_block(self, p: np.ndarray) -> np.ndarray:
        """The slot parameters of ``p`` as a writable view ``(N, n_slots, 5)``."""
        end = self.off_obs + self.horizon * N_SLOT * self.n_slots
        return p[self.off_obs : end].reshape(self.horizon, self.n_slots, N_SLOT)

    def reference_block(self, p: np.ndarray) -> np.ndarray:
        """The reference parameters of ``p`` as a writable view ``(N+1, 5)``."""
        return p[self.off_ref : self.off_obs].reshape(self.horizon + 1, N_REF)

    def states(self, w: np.ndarray) -> np.ndarray:
        """``[px, py, psi, v]`` of every step ``(N+1, 4)`` in ``w`` (a copy)."""
        N, s = self.horizon, self.stride
        out = np.empty((N + 1, NX))
        out[:N] = w[: N * s].reshape(N, s)[:, :NX]
        out[N] = w[N * s : N * s + NX]
        return out

    def controls(self, w: np.ndarray) -> np.ndarray:
        """``[a, delta]`` of every stage ``(N, 2)`` in ``w`` (a view)."""
        N, s = self.horizon, self.stride
        return w[: N * s].reshape(N, s)[:, NZ : NZ + NU]

    def shifted(self, w: np.ndarray, z0: np.ndarray) -> np.ndarray:
        """``w`` one step on: stage ``k`` takes stage ``k + 1``'s variables, the last stage
        keeps its input and takes ``z_N``, ``z_N`` is kept, ``z_0 = z0``."""
        N, s = self.horizon, self.stride
        out = np.empty_like(w)
        out[: (N - 1) * s] = w[s : N * s]
        out[(N - 1) * s : (N - 1) * s + NZ] = w[N * s :]
        out[(N - 1) * s + NZ : N * s] = w[(N - 1) * s + NZ : N * s]
        out[N * s :] = w[N * s :]
        out[:NZ] = z0
        return out

    def stage_variables(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States ``(N+1, NZ)`` and stage inputs ``(N, N_INPUT)`` of ``w`` (copies)."""
        return w[self.z_idx], w[self.u_idx]

    def assemble(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """``w`` from states ``(N+1, NZ)`` and stage inputs ``(N, N_INPUT)``."""
        w = np.zeros(self.n_w)
        w[self.z_idx] = states
        w[self.u_idx] = inputs
        return w


@dataclass(frozen=True)
class BoundsTemplate:
    """The constant part of the variable bounds; :meth:`bounds` adds what varies per call.

    Attributes
    ----------
    layout : Layout
    vehicle : VehicleParams
    dt : float
        Step [s].
    fix_initial : bool
        Bound ``z_0`` to the initial state (``lbx = ubx = z0``, the QP-based solvers: HPIPM
        takes it as a box); the NLPs have an equality row for it instead.
    lower, upper : ndarray, shape (n_w,)
        Speeds ``>= 0``, input and slack bounds; everything else unbounded.
    braking : ndarray, shape (N,)
        Speed [m/s] lost by step ``k`` braking at 0.9 of ``brake_max``.
    """

    layout: Layout
    vehicle: VehicleParams
    dt: float
    fix_initial: bool
    lower: np.ndarray = field(init=False, repr=False)
    upper: np.ndarray = field(init=False, repr=False)
    braking: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        lay, vp = self.layout, self.vehicle
        lbx = np.full(lay.n_w, -np.inf)
        ubx = np.full(lay.n_w, np.inf)
        lbx[lay.speed_idx] = 0.0
        ui = lay.u_idx
        lbx[ui[:, 0]], ubx[ui[:, 0]] = -vp.brake_max, vp.accel_max
        lbx[ui[:, 1]], ubx[ui[:, 1]] = -vp.steer_max, vp.steer_max
        lbx[ui[:, NU:]] = 0.0
        object.__setattr__(self, "lower", lbx)
        object.__setattr__(self, "upper", ubx)
        steps = np.arange(1, lay.horizon + 1)
        # speed lost per step braking at 0.9 of the maximum [m/s]
        object.__setattr__(self, "braking", 0.9 * vp.brake_max * self.dt * steps)

    def speed_bounds(self, v0: float, speed_limit: float | None = None) -> np.ndarray:
        """Upper speed bounds [m/s] of steps ``1..N``: the limit (default ``v_max``), or braking
        down to it at 0.9 of the maximum from ``v0``."""
        vp = self.vehicle
        limit = vp.v_max if speed_limit is None else min(vp.v_max, float(speed_limit))
        return np.maximum(limit, v0 - self.braking)

    def bounds(self, z0: np.ndarray, vmax: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``lbx, ubx`` for the initial state ``z0`` and speed bounds ``vmax`` (fresh arrays)."""
        lbx, ubx = self.lower.copy(), self.upper.copy()
        if self.fix_initial:
            z_pos = self.layout.z_idx[0]
            lbx[z_pos] = ubx[z_pos] = z0
        ubx[self.layout.speed_idx] = vmax
        return lbx, ubx


def path_bounds(n_path: int, steer_rate_max: float, dt: float) -> tuple[list[float], list[float]]:
    """Lower and upper bounds of one stage's path-constraint rows: the steering-rate change
    ``|delta_k - delta_{k-1}| <= steer_rate_max dt`` [rad], then soft rows ``>= 0``."""
    rate = steer_rate_max * dt
    return [-rate] + [0.0] * (n_path - 1), [rate] + [math.inf] * (n_path - 1)
