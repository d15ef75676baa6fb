"""The arguments of :meth:`planner.MPCPlanner.solve`: programming errors raise, non-finite
values are described for the braking fallback's status (a closed loop is never crashed by one
bad measurement)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Real

import numpy as np

from planner.config import MPCConfig
from planner.constraints import ObstacleArrays, check_levels, step_confidences
from planner.reference import ReferencePath
from planner.vehicle import NU, NX
from prediction.arrays import PredictionArrays
from prediction.contract import Prediction
from prediction.errors import InputError, ParameterError
from prediction.validation import check_positive, check_shape


def nonfinite(value: object) -> bool:
    """``value`` is a number that is NaN or infinite (False for anything else)."""
    return isinstance(value, Real) and not isinstance(value, bool) and not math.isfinite(value)


def obstacle_fault(obstacles: object) -> str | None:
    """The first obstacle holding a non-finite value (None: all finite, or not obstacles at
    all, which :func:`planner.constraints.as_obstacle_tracks` reports). A branch of packed
    predictions (:class:`~prediction.arrays.PredictionArrays`) is numbered within them."""
    if isinstance(obstacles, ObstacleArrays):
        arrays = (obstacles.centers, obstacles.shape_matrices)
        return (
            None
            if all(np.all(np.isfinite(a)) for a in arrays)
            else "obstacles (ObstacleArrays) hold non-finite values"
        )
    preds = [obstacles] if isinstance(obstacles, Prediction | PredictionArrays) else obstacles
    if not isinstance(preds, Sequence) or isinstance(preds, str | bytes):
        return None
    for i, pred in enumerate(preds):
        if isinstance(pred, PredictionArrays):
            fault = _packed_fault(i, pred)
            if fault is not None:
                return fault
            continue
        if not isinstance(pred, Prediction):
            continue
        if nonfinite(pred.ts):
            return f"obstacles[{i}].ts is {pred.ts}"
        for b, branch in enumerate(pred.branches):
            means, covs = np.asarray(branch.means), np.asarray(branch.covs)
            if not (np.all(np.isfinite(means[:, :2])) and np.all(np.isfinite(covs[:, :2, :2]))):
                return f"obstacles[{i}] branch {b} has non-finite means or covariances"
    return None


def _packed_fault(i: int, pred: PredictionArrays) -> str | None:
    """The non-finite value of packed predictions ``obstacles[i]``, described (None: finite)."""
    if nonfinite(pred.ts):
        return f"obstacles[{i}].ts is {pred.ts}"
    means, covs = np.asarray(pred.means), np.asarray(pred.pos_covs)
    ok = np.isfinite(means[:, :, :2]).all(axis=(1, 2)) & np.isfinite(covs[:, :, :2, :2]).all(axis=(1, 2, 3))
    bad = np.flatnonzero(~ok)
    return f"obstacles[{i}] branch {int(bad[0])} has non-finite means or covariances" if bad.size else None


def _first_nonfinite(name: str, arr: np.ndarray) -> str | None:
    """``"name[i] is v"`` for the first non-finite entry of ``arr`` (None: all finite)."""
    if all(map(math.isfinite, arr.tolist())):
        return None
    bad = np.flatnonzero(~np.isfinite(arr))
    return f"{name}[{bad[0]}] is {arr[bad[0]]}" if bad.size else None


def input_fault(
    x0: np.ndarray,
    u_last: np.ndarray,
    obstacles: object,
    stop_s: float | None,
    time_offset: float,
    speed_limit: float | None,
    radii: object,
) -> str | None:
    """The first non-finite input of :meth:`planner.MPCPlanner.solve`, described for the
    fallback's status (None: every input is finite). Predictions are only checked when their
    resampling fails (see ``MPCPlanner.obstacle_tracks``): a walk over every branch costs a
    fifth of a millisecond per call."""
    for name, arr in (("x0", x0), ("u_prev", u_last)):
        fault = _first_nonfinite(name, arr)
        if fault is not None:
            return fault
    for name, value in (("stop_s", stop_s), ("time_offset", time_offset), ("speed_limit", speed_limit)):
        if nonfinite(value):
            return f"{name} is {value}"
    if radii is not None and not isinstance(radii, str):
        try:
            r = np.asarray(radii, dtype=float)
        except (TypeError, ValueError):
            r = np.zeros(0)  # not numbers: as_obstacle_tracks raises for it
        if not np.all(np.isfinite(r)):
            return f"obstacle_radii hold non-finite values: {r.tolist()}"
    return obstacle_fault(obstacles) if isinstance(obstacles, ObstacleArrays) else None


def check_call(
    config: MPCConfig,
    x0: object,
    reference: object,
    u_prev: object,
    stop_s: object,
    confidence: float | None,
    horizon_risk: float | None,
    speed_limit: float | None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Shapes and types of the arguments (programming errors raise; non-finite values are
    left to :func:`input_fault`).

    Returns
    -------
    x0 : ndarray, shape (4,)
    u_prev : ndarray, shape (2,) or None
    confidences : ndarray, shape (N+1,) or None
        The per-call levels, None for the config's.
    """
    x0 = check_shape("x0", x0, (NX,))
    if not isinstance(reference, ReferencePath):
        raise InputError(f"reference must be a ReferencePath, got {type(reference).__name__}")
    u_last = None if u_prev is None else check_shape("u_prev", u_prev, (NU,))
    if stop_s is not None and (isinstance(stop_s, bool) or not isinstance(stop_s, Real)):
        raise InputError(f"stop_s must be a number [m] or None, got {stop_s!r}")
    if confidence is not None and horizon_risk is not None:
        raise ParameterError("pass at most one of confidence and horizon_risk")
    if speed_limit is not None and not nonfinite(speed_limit):
        check_positive("speed_limit", speed_limit)
    if confidence is None and horizon_risk is None:
        return x0, u_last, None
    levels = step_confidences(
        config.horizon,
        confidence=config.confidence if confidence is None else confidence,
        horizon_risk=horizon_risk,
        scheme=config.risk_scheme,
    )
    check_levels(levels, config.chance_form, "solve(confidence=/horizon_risk=)")
    return x0, u_last, levels
