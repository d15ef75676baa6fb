"""Initial guesses of the solver runs: the warm start and the cold guess along the path."""

from __future__ import annotations

import math

import numpy as np

from planner.layout import N_INPUT, NZ, Layout
from planner.reference import ReferencePath
from planner.vehicle import NU


class WarmStart:
    """The previous solution shifted by one step, or a braking plan to restart from.

    Parameters
    ----------
    layout : Layout
    dt : float
        Step [s].
    """

    def __init__(self, layout: Layout, dt: float) -> None:
        self.layout = layout
        self.dt = dt
        self.reset()

    def reset(self) -> None:
        """Forget the previous solution and the braking plan."""
        self.solution: np.ndarray | None = None
        self._braking: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def available(self) -> bool:
        """A warm start exists (a previous solution or a braking plan)."""
        return self.solution is not None or self._braking is not None

    def keep(self, w: np.ndarray) -> None:
        """Warm-start the next call from the accepted solution ``w``."""
        self.solution = w

    def restart_from(self, states: np.ndarray, controls: np.ndarray) -> None:
        """Warm-start the next call from a braking plan ``(N+1, 4)``, ``(N, 2)``."""
        self.solution = None
        self._braking = (states, controls)

    def guess(self, z0: np.ndarray, reference: ReferencePath, s0: float) -> np.ndarray:
        """The shifted previous solution, the shifted braking plan (used once), or
        :func:`cold_guess`; its step 0 is ``z0``."""
        N = self.layout.horizon
        if self.solution is not None:
            return self.layout.shifted(self.solution, z0)
        if self._braking is not None:
            xs, us = self._braking
            self._braking = None
            Z = np.hstack([np.vstack([xs[1:], xs[-1:]]), np.vstack([us, us[-1:], us[-1:]])[: N + 1]])
            U = np.zeros((N, N_INPUT))
            U[:, :NU] = np.vstack([us[1:], us[-1:]])
            Z[0] = z0
            return self.layout.assemble(Z, U)
        return cold_guess(self.layout, self.dt, z0, reference, s0)


def cold_guess(layout: Layout, dt: float, z0: np.ndarray, reference: ReferencePath, s0: float) -> np.ndarray:
    """A run along the path from the arc length ``s0`` [m] at the current speed, inputs held.

    Parameters
    ----------
    layout : Layout
    dt : float
        Step [s].
    z0 : ndarray, shape (6,)
        Current state and previous input.
    reference : ReferencePath
    s0 : float
        Arc length [m] of the current position.
    """
    N = layout.horizon
    s = s0 + max(z0[3], 0.0) * dt * np.arange(N + 1)
    pose = reference.pose_at(s)
    Z = np.zeros((N + 1, NZ))
    Z[:, :2] = pose[:, :2]
    Z[:, 2] = pose[:, 2] + 2 * math.pi * np.round((z0[2] - pose[0, 2]) / (2 * math.pi))
    Z[:, 3] = max(z0[3], 0.0)
    Z[:, 4:] = z0[4:]
    U = np.zeros((N, N_INPUT))
    U[:, :NU] = z0[4:]
    Z[0] = z0
    return layout.assemble(Z, U)
