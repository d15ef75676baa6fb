"""What a closed loop needs of a planner: :class:`MPCPlanner` and :class:`FailSafePlanner`
both satisfy :class:`Planner`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from planner.config import MPCConfig
from planner.reference import ReferencePath

if TYPE_CHECKING:
    from planner.mpc import PlanResult


@runtime_checkable
class Planner(Protocol):
    """A receding-horizon planner: built once, reset per episode, solved every step.

    Attributes
    ----------
    config : MPCConfig
        Horizon, step, vehicle, levels (the closed loop sizes its predictions by them).
    """

    config: MPCConfig

    @property
    def disc_offsets(self) -> np.ndarray:
        """Longitudinal offsets [m] of the ego discs from the body centre."""
        ...

    @property
    def disc_radius(self) -> float:
        """Radius [m] of each ego disc."""
        ...

    def reset(self) -> None:
        """Forget the warm start and everything learnt from earlier calls."""
        ...

    def solve(
        self,
        x0: np.ndarray,
        obstacles: object = None,
        *,
        reference: ReferencePath,
        u_prev: np.ndarray | None = None,
        stop_s: float | None = None,
        time_offset: float = 0.0,
        speed_limit: float | None = None,
        obstacle_radii: Sequence[float] | np.ndarray | None = None,
    ) -> PlanResult:
        """Plan one step from ``x0`` (see :meth:`planner.MPCPlanner.solve`); apply
        ``result.control``."""
        ...
