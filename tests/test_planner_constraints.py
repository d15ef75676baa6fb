"""Obstacle inputs -> solver slots: risk allocation, time resampling, nearest-first slots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import (
    ObstacleArrays,
    VehicleParams,
    mahalanobis_radius,
    risk_allocation,
    step_confidences,
)
from planner.constraints import (
    PARK_OFFSET,
    as_obstacle_tracks,
    assign_slots,
    ellipse_values,
    tracks_from_arrays,
)
from prediction.contract import Branch, Prediction
from prediction.errors import InputError, ParameterError
from prediction.gaussian import chi2_quantile, shape_matrix_from_axes
from tests.synthetic_predictions import constant_velocity_prediction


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
    # default half-plane form: the 1-D normal quantile Phi^-1(0.99) = 2.3263
    assert tr.semi_axes[0, 3, 0] == pytest.approx(2.3263478740408408 * np.sqrt(var))
    full = as_obstacle_tracks([pred], dt=0.1, n_steps=20, confidences=conf, chance_form="ellipse")
    assert full.semi_axes[0, 3, 0] == pytest.approx(np.sqrt(chi2_quantile(0.99) * var))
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


# --------------------------------------------------------------------------- chance constraints
def test_mahalanobis_radius_reference_values() -> None:
    # Phi^-1(0.99) = 2.32635, Phi^-1(0.95) = 1.64485; chi2_2(0.99) = 9.21034
    np.testing.assert_allclose(mahalanobis_radius([0.99, 0.95]), [2.3263479, 1.6448536], rtol=1e-7)
    assert mahalanobis_radius(0.99, "ellipse") == pytest.approx(math.sqrt(9.2103404), rel=1e-7)
    with pytest.raises(ParameterError, match="above 0.5"):
        mahalanobis_radius(0.4)
    with pytest.raises(ParameterError, match="chance form"):
        mahalanobis_radius(0.99, "box")
    with pytest.raises(ParameterError, match="between 0 and 1"):
        mahalanobis_radius(np.nan, "ellipse")


def _one_step_prediction(cov: np.ndarray) -> Prediction:
    means = np.zeros((2, 4))
    covs = np.zeros((2, 4, 4))
    covs[:, :2, :2] = cov
    covs[:, 2, 2] = covs[:, 3, 3] = 1e-6
    return Prediction(0.1, 1, (Branch((), means, covs, (), 1.0),))


def _tangent_collision_rate(
    form: str,
    cov: np.ndarray,
    direction: float,
    heading: float,
    rng: np.random.Generator,
    r_ped: float = 0.3,
    planner_radius: float | None = None,
) -> float:
    """Empirical P(pedestrian body of radius ``r_ped`` touches the 5 x 2 m car) with the car
    placed where its tightest disc constraint (body radius ``planner_radius``, default
    ``r_ped``) is exactly active."""
    from scenarios.closed_loop import ego_clearance

    vp = VehicleParams()
    off, radius = vp.disc_offsets(3), vp.disc_radius(3)
    tracks = as_obstacle_tracks(
        [_one_step_prediction(cov)],
        dt=0.1,
        n_steps=1,
        confidences=np.full(2, 0.99),
        radii=[r_ped if planner_radius is None else planner_radius],
        chance_form=form,
    )
    u = np.array([math.cos(direction), math.sin(direction)])
    axis = np.array([math.cos(heading), math.sin(heading)])

    def value(t: float) -> float:
        discs = t * u + off[:, None] * axis
        return float(ellipse_values(np.repeat(discs[None], 2, 0), tracks, radius)[0, 1].min())

    lo, hi = 0.0, 50.0
    for _ in range(60):  # bisection on the distance where min_disc value == 1
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if value(mid) < 1.0 else (lo, mid)
    ego = np.array([*(hi * u), heading, 0.0])
    pts = rng.multivariate_normal(np.zeros(2), cov, 200_000)
    return float(np.mean(ego_clearance(ego, pts, np.full(len(pts), r_ped)) < 0.0))


@pytest.mark.parametrize("form, expected", [("halfplane", 0.01), ("ellipse", 0.0012)])
def test_chance_constraint_is_tight_against_a_half_plane(form: str, expected: float) -> None:
    """A disc of 100 m is locally a half-plane: at the constraint boundary the pedestrian is
    inside it with probability 1 - Phi(k): 1 % for the half-plane form at 0.99 (tight), and
    1 - Phi(3.035) = 0.12 % for the 2-D 99 % ellipse."""
    big = 100.0
    cov = np.diag([1.0, 1.0])
    tracks = as_obstacle_tracks(
        [_one_step_prediction(cov)],
        dt=0.1,
        n_steps=1,
        confidences=np.full(2, 0.99),
        radii=[0.0],
        chance_form=form,
    )
    lo, hi = 0.0, 200.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        disc = np.array([[[mid, 0.0]]] * 2)
        lo, hi = (mid, hi) if ellipse_values(disc, tracks, big)[0, 1, 0] < 1.0 else (lo, mid)
    assert hi - big == pytest.approx(float(mahalanobis_radius(0.99, form)), rel=1e-6)
    pts = np.random.default_rng(11).standard_normal((400_000, 2))
    rate = float(np.mean(np.hypot(pts[:, 0] - hi, pts[:, 1]) <= big))
    assert rate == pytest.approx(expected, rel=0.1)


def test_halfplane_chance_constraint_bounds_collision_probability() -> None:
    """At the boundary of the planner's constraint the Monte-Carlo collision rate with the
    5 x 2 m car stays below 1 - confidence = 1 %; the 2-D ellipse form is an order of magnitude
    more conservative, and leaving out the pedestrian's body radius raises the rate."""
    rng = np.random.default_rng(3)
    for _ in range(4):
        a, b = rng.uniform(0.2, 1.5, 2)
        ang = rng.uniform(0.0, np.pi)
        rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
        cov = rot @ np.diag([a * a, b * b]) @ rot.T
        d = rng.uniform(0.0, 2 * np.pi)
        heading = d + rng.choice([0.0, np.pi / 2])  # head-on or broadside
        half = _tangent_collision_rate("halfplane", cov, d, heading, rng)
        full = _tangent_collision_rate("ellipse", cov, d, heading, rng)
        bare = _tangent_collision_rate("halfplane", cov, d, heading, rng, r_ped=0.3, planner_radius=0.0)
        assert half <= 0.01 + 4 * math.sqrt(0.01 * 0.99 / 200_000)
        assert full < half < bare


def test_obstacle_radii_grow_each_track_in_one_minkowski_step() -> None:
    pred = constant_velocity_prediction((0.0, 0.0), (1.0, 0.0), horizon=5, ts=0.1, sigma_rate=0.5)
    conf = np.full(6, 0.99)
    tr = as_obstacle_tracks([pred, pred], dt=0.1, n_steps=5, confidences=conf, radii=[0.0, 0.4])
    np.testing.assert_allclose(tr.radii, [0.0, 0.4])
    E = tr.shape_matrices(1.3)
    np.testing.assert_allclose(E[0], shape_matrix_from_axes(tr.semi_axes[0], tr.angles[0], 1.3))
    np.testing.assert_allclose(E[1], shape_matrix_from_axes(tr.semi_axes[1], tr.angles[1], 1.7))
    with pytest.raises(InputError, match="one per prediction"):
        as_obstacle_tracks([pred], dt=0.1, n_steps=5, confidences=conf, radii=[0.1, 0.2])
    with pytest.raises(InputError, match=">= 0"):
        as_obstacle_tracks([pred], dt=0.1, n_steps=5, confidences=conf, radii=[-0.1])
    with pytest.raises(InputError, match="finite"):
        as_obstacle_tracks([pred], dt=0.1, n_steps=5, confidences=conf, radii=[np.nan])
    with pytest.raises(InputError, match="sequence of 0 radii"):
        as_obstacle_tracks(None, dt=0.1, n_steps=5, confidences=conf, radii=0.3)
