"""Baseline predictors with the same :class:`~prediction.contract.Predictor` interface."""

from prediction.baselines.constant_velocity import ConstantVelocityPredictor
from prediction.baselines.grid import GridParams, SemanticGrid, rasterise
from prediction.baselines.rl import RLParams, RLPredictor, arm_end_goals
from prediction.baselines.value_iteration import (
    ValueFunction,
    ValueIterationParams,
    clear_cache,
    default_cache_dir,
)

__all__ = [
    "ConstantVelocityPredictor",
    "GridParams",
    "SemanticGrid",
    "rasterise",
    "RLParams",
    "RLPredictor",
    "arm_end_goals",
    "ValueFunction",
    "ValueIterationParams",
    "clear_cache",
    "default_cache_dir",
]
# the solver itself is ``prediction.baselines.value_iteration.value_iteration``; it is not
# re-exported so that the name ``prediction.baselines.value_iteration`` stays the module
