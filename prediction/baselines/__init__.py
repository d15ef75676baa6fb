"""Baseline predictors with the same :class:`~prediction.contract.Predictor` interface."""

from prediction.baselines.constant_velocity import ConstantVelocityPredictor

__all__ = ["ConstantVelocityPredictor"]
