"""Obstacle inputs -> solver slots: risk allocation, time resampling, nearest-first slots."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import ObstacleArrays, risk_allocation, step_confidences
from planner.constraints import (
    PARK_OFFSET,
    as_obstacle_tracks,
    assign_slots,
    tracks_from_arrays,
)
from planner.synthetic import constant_velocity_prediction
from prediction.errors import InputError, ParameterError
from prediction.gaussian import chi2_quantile, shape_matrix_from_axes


@settings(max_examples=80, deadline=None)
@given(
    risk=st.floats(1e-6, 0.5),
    n=st.integers(1, 80),
    scheme=st.sampled_from(["uniform", "linear"]),
)
def test_risk_allocation_satisfies_booles_bound(risk: float, n: int, scheme: str) -> None:
    delta = risk_allocation(risk, n, scheme)
    assert delta.shape == (n,)
    assert np.all((delta > 0) & (delta < 1))
    assert delta.sum() <= risk * (1 + 1e-12)
    conf = step_confidences(n, horizon_risk=risk, scheme=scheme)
    # the union bound over the constrained steps 1..N of the per-step outside probabilities
    assert np.sum(1 - conf[1:]) <= risk * (1 + 1e-12)
    if scheme == "linear" and n > 1:
        assert np.all(np.diff(delta) > 0)


def test_horizon_risk_gives_larger_ellipses_than_per_step_level() -> None:
    conf = step_confidences(30, horizon_risk=0.01)
    assert np.all(conf > 0.99)
    assert chi2_quantile(float(conf[1])) > chi2_quantile(0.99)
    with pytest.raises(ParameterError, match="scheme"):
        risk_allocation(0.01, 10, "optimal")


def test_predictions_are_resampled_in_time_and_held_past_their_horizon() -> None:
    # ts = 0.2 s, 5 steps (1 s); MPC dt = 0.1 s, 20 steps (2 s)
    pred = constant_velocity_prediction((0.0, 0.0), (1.0, 0.0), horizon=5, ts=0.2, sigma_rate=0.5)
    conf = np.full(21, 0.99)
    tr = as_obstacle_tracks([pred], dt=0.1, n_steps=20, confidences=conf)
    assert tr.centers.shape == (1, 21, 2)
    np.testing.assert_allclose(tr.centers[0, :11, 0], 0.1 * np.arange(11), atol=1e-12)
    np.testing.assert_allclose(tr.centers[0, 10:, 0], 1.0)  # held
    sigma = 0.1 + 0.5 * 0.3  # exact at t = 0.3 s (linear sigma -> interpolated variance)
    var = 0.5 * ((0.1 + 0.5 * 0.2) ** 2 + (0.1 + 0.5 * 0.4) ** 2)
    assert tr.semi_axes[0, 3, 0] == pytest.approx(np.sqrt(chi2_quantile(0.99) * var))
    assert sigma**2 <= var  # interpolating variances is conservative
    # time offset: a 0.5 s old prediction starts half-way
    old = as_obstacle_tracks([pred], dt=0.1, n_steps=20, confidences=conf, time_offset=0.5)
    assert old.centers[0, 0, 0] == pytest.approx(0.5)


def test_plain_arrays_round_trip_to_axes() -> None:
    axes = np.array([[[3.0, 1.0]] * 4])
    ang = np.array([[0.3] * 4])
    E = shape_matrix_from_axes(axes, ang)
    tr = tracks_from_arrays(ObstacleArrays(np.zeros((1, 4, 2)), E), 3)
    np.testing.assert_allclose(tr.semi_axes, axes, rtol=1e-9)
    np.testing.assert_allclose(tr.shape_matrices(0.0), E, rtol=1e-9)


def test_slots_are_filled_nearest_first_and_parked_far() -> None:
    n = 5
    centres = np.zeros((3, n + 1, 2))
    centres[:, :, 0] = np.array([30.0, 10.0, 20.0])[:, None]
    E = np.tile(np.eye(2), (3, n + 1, 1, 1))
    tr = tracks_from_arrays(ObstacleArrays(centres, E), n)
    ego = np.zeros((n + 1, 2))
    slots = assign_slots(tr, ego, n_slots=2, inflate=1.0)
    assert slots.n_dropped == 1
    np.testing.assert_allclose(slots.centers[:, :, 0], [[10.0, 20.0]] * n)
    np.testing.assert_allclose(slots.shape_params[0, 0], [0.25, 0.0, 0.25])  # radius 1 + 1
    wide = assign_slots(tr, ego, n_slots=5, inflate=1.0)
    assert wide.n_dropped == 0
    assert not wide.active[:, 3:].any()
    d = wide.centers[:, 3:] - ego[1:, None]
    q = wide.shape_params[:, 3:, 0] * d[..., 0] ** 2 + wide.shape_params[:, 3:, 2] * d[..., 1] ** 2
    assert np.all(q > 1.5)  # a parked slot is satisfied with margin near the ego
    assert np.all(np.abs(d) >= PARK_OFFSET - 1e-9)


def test_bad_obstacle_inputs_fail_at_the_call() -> None:
    with pytest.raises(InputError, match=r"obstacles.shape_matrices must have shape \(2, 4, 2, 2\)"):
        ObstacleArrays(np.zeros((2, 4, 2)), np.zeros((2, 4, 2)))
    with pytest.raises(InputError, match="positive definite"):
        ObstacleArrays(np.zeros((1, 4, 2)), np.zeros((1, 4, 2, 2)))
    with pytest.raises(InputError, match="non-finite"):
        ObstacleArrays(np.full((1, 4, 2), np.nan), np.tile(np.eye(2), (1, 4, 1, 1)))
    good = ObstacleArrays(np.zeros((1, 4, 2)), np.tile(np.eye(2), (1, 4, 1, 1)))
    with pytest.raises(InputError, match=r"shape \(M, 6, 2\) for horizon N = 5"):
        tracks_from_arrays(good, 5)
    with pytest.raises(InputError, match="must be None, an ObstacleArrays or a list"):
        as_obstacle_tracks(42, dt=0.1, n_steps=3, confidences=np.full(4, 0.99))
    with pytest.raises(InputError, match=r"obstacles\[0\] must be a prediction"):
        as_obstacle_tracks([np.zeros(3)], dt=0.1, n_steps=3, confidences=np.full(4, 0.99))
