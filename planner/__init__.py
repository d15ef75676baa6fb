"""Chance-constrained MPC planner for the ego car (consumes the prediction contract).

Public API::

    from planner import MPCConfig, MPCPlanner, straight_path
    planner = MPCPlanner(MPCConfig(horizon=30, n_slots=8, n_discs=3))
    path = straight_path((2.0, -40.0), math.pi / 2, 80.0)   # or any ReferencePath
    result = planner.solve(x0, predictions, reference=path)   # -> PlanResult
    result.control                                            # [a, delta] to apply

:class:`Planner` is what a closed loop needs of a planner (``config``, ``reset``, ``solve``,
the disc cover); :class:`MPCPlanner` and :class:`FailSafePlanner` satisfy it.
"""

from planner.config import QP_SOLVERS, RESCUE_SOLVERS, SOLVERS, CostWeights, MPCConfig
from planner.constraints import (
    CHANCE_FORMS,
    RISK_SCHEMES,
    ObstacleArrays,
    mahalanobis_radius,
    risk_allocation,
    step_confidences,
)
from planner.failsafe import FailSafePlanner
from planner.fallback import braking_plan
from planner.mpc import MPCPlanner, PlanResult
from planner.protocol import Planner
from planner.reference import ReferencePath, straight_path
from planner.vehicle import VehicleParams, casadi_step, rollout, step

__all__ = [
    "FailSafePlanner",
    "CHANCE_FORMS",
    "CostWeights",
    "MPCConfig",
    "MPCPlanner",
    "ObstacleArrays",
    "PlanResult",
    "Planner",
    "QP_SOLVERS",
    "RESCUE_SOLVERS",
    "RISK_SCHEMES",
    "SOLVERS",
    "ReferencePath",
    "VehicleParams",
    "braking_plan",
    "casadi_step",
    "mahalanobis_radius",
    "risk_allocation",
    "rollout",
    "step",
    "step_confidences",
    "straight_path",
]
