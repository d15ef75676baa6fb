"""Closed-loop behaviour of the MPC planner (short horizons and few slots to stay fast)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from planner import (
    MPCConfig,
    MPCPlanner,
    ObstacleArrays,
    mahalanobis_radius,
    step,
    straight_path,
)
from planner.vehicle import disc_centers
from prediction.errors import InputError, ParameterError
from scenarios.routes import intersection_paths
from tests.synthetic_predictions import constant_velocity_prediction

PATH = straight_path((2.0, -80.0), math.pi / 2, 200.0, speed=8.0)
TOL = MPCConfig().violation_tolerance


def run(planner, x, obstacles_at, steps, path=PATH):
    """Closed loop on the planner's own model; ``obstacles_at(k, x)`` gives the obstacles."""
    results, xs = [], [x]
    for k in range(steps):
        r = planner.solve(x, obstacles_at(k, x), reference=path)
        results.append(r)
        x = step(x, r.control, planner.config.dt)
        xs.append(x)
    return results, np.array(xs)


def static_disc(n_steps: int, centre=(2.0, -40.0), radius=1.5) -> ObstacleArrays:
    c = np.tile(np.asarray(centre, float), (1, n_steps + 1, 1))
    return ObstacleArrays(c, np.tile(np.eye(2) / radius**2, (1, n_steps + 1, 1, 1)))


def clearance(xs: np.ndarray, planner: MPCPlanner, centre, radius) -> float:
    """Smallest distance [m] between an ego disc and a circle (negative = overlap)."""
    d = disc_centers(xs, planner.disc_offsets) - np.asarray(centre)
    return float(np.min(np.hypot(d[..., 0], d[..., 1])) - radius - planner.disc_radius)


@pytest.fixture(scope="module")
def rti():
    return MPCPlanner(MPCConfig(horizon=20, n_slots=2, n_discs=3))


def test_free_road_tracks_reference_speed_and_path(rti) -> None:
    rti.reset()
    x0 = np.array([2.8, -70.0, math.pi / 2 + 0.1, 4.0])
    results, xs = run(rti, x0, lambda k, x: None, 80)
    assert all(r.success and not r.used_fallback for r in results)
    assert abs(xs[-1, 0] - 2.0) < 0.05
    assert abs(xs[-1, 2] - math.pi / 2) < 0.01
    assert abs(xs[-1, 3] - 8.0) < 0.1
    assert max(r.corridor_violation for r in results) == 0.0
    # input limits hold all the way
    u = np.array([r.control for r in results])
    assert np.all(u[:, 0] <= 3.0 + 1e-6) and np.all(np.abs(u[:, 1]) <= math.pi / 4 + 1e-6)
    assert np.all(np.abs(np.diff(u[:, 1])) <= 1.0 * 0.1 + 1e-6)


@pytest.mark.parametrize("name", ["left", "right"])
def test_intersection_turns_are_tracked(rti, name) -> None:
    rti.reset()
    path = intersection_paths(approach_length=30.0)[name]
    results, xs = run(rti, np.array([2.0, -35.0, math.pi / 2, 6.0]), lambda k, x: None, 70, path)
    assert all(r.success for r in results)
    assert np.max(np.abs(path.lateral_error(xs[:, :2]))) < 0.4
    exit_heading = math.pi if name == "left" else 0.0
    assert abs(xs[-1, 2] - exit_heading) < 0.05
    assert path.project(xs[-1, :2]) > 30.0 + (13 if name == "left" else 9) * math.pi / 2


@pytest.mark.parametrize("solver", ["rti", "fatrop", "ipopt"])
def test_static_ellipse_in_lane_car_stops_before_it(solver) -> None:
    # a narrow corridor leaves no room to pass: the car must stop short of the ellipse
    cfg = MPCConfig(horizon=20, n_slots=1, solver=solver, corridor_left=0.5)
    planner = MPCPlanner(cfg)
    obs = static_disc(cfg.horizon)
    results, xs = run(planner, np.array([2.0, -70.0, math.pi / 2, 8.0]), lambda k, x: obs, 70)
    assert max(r.max_violation for r in results) <= TOL
    assert clearance(xs, planner, (2.0, -40.0), 1.5) > -1e-3
    assert xs[-1, 3] < 0.5 and xs[-1, 1] < -40.0


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_static_ellipse_in_lane_car_stops_or_passes_without_violation(solver) -> None:
    # room to swerve into the opposite lane: either outcome is fine, entering the ellipse is not
    planner = MPCPlanner(MPCConfig(horizon=20, n_slots=2, solver=solver))
    obs = static_disc(planner.config.horizon)
    results, xs = run(planner, np.array([2.0, -70.0, math.pi / 2, 8.0]), lambda k, x: obs, 80)
    assert max(r.max_violation for r in results) <= TOL
    assert clearance(xs, planner, (2.0, -40.0), 1.5) > -0.02  # the discs cover the body
    passed = xs[-1, 1] > -30.0
    stopped = xs[-1, 3] < 0.1 and xs[-1, 1] < -40.0
    assert passed or stopped
    if solver == "ipopt":
        assert passed  # the converged NLP finds the way round


def crossing(k, x):
    """A pedestrian walking east across the ego lane at y = -45 m, re-predicted every step."""
    pos = np.array([-4.0, -45.0]) + np.array([1.3, 0.0]) * 0.1 * k
    return [constant_velocity_prediction(tuple(pos), (1.3, 0.0), horizon=30)]


def crossing_clearance(xs: np.ndarray, planner: MPCPlanner) -> float:
    peds = np.array([-4.0, -45.0]) + np.array([1.3, 0.0]) * 0.1 * np.arange(len(xs))[:, None]
    d = disc_centers(xs, planner.disc_offsets) - peds[:, None]
    return float(np.min(np.hypot(d[..., 0], d[..., 1])) - planner.disc_radius)


def test_crossing_pedestrian_predicted_ellipses_are_not_violated(rti) -> None:
    rti.reset()
    results, xs = run(rti, np.array([2.0, -75.0, math.pi / 2, 8.0]), crossing, 80)
    assert max(r.max_violation for r in results) <= TOL
    assert not any(r.used_fallback for r in results)
    # the pedestrian walks on the predicted mean: the discs stay at least k * sigma0 clear
    assert crossing_clearance(xs, rti) > float(mahalanobis_radius(0.99)) * 0.1
    assert xs[-1, 1] > -40.0  # and it did get through


def test_failed_warm_started_rti_is_restarted_cold(rti, monkeypatch) -> None:
    """When the warm-started RTI iterate fails, the planner retries from a fresh guess along
    the path and adopts that plan (before any fallback)."""
    rti.reset()
    x = np.array([2.0, -60.0, math.pi / 2, 8.0])
    rti.solve(x, None, reference=PATH)  # a warm start exists now
    real_attempt, calls = rti._attempt, []

    def failing_first(w0, *args):
        out = real_attempt(w0, *args)
        calls.append(w0.copy())
        return replace(out, ok=False, status="forced failure") if len(calls) == 1 else out

    monkeypatch.setattr(rti, "_attempt", failing_first)
    r = rti.solve(step(x, np.zeros(2), 0.1), None, reference=PATH)
    assert len(calls) == 2 and not np.allclose(calls[0], calls[1])  # warm, then cold guess
    assert r.status.startswith("cold restart") and not r.used_fallback and r.success


def test_crossing_pedestrian_with_rescue_solver_needs_no_fallback() -> None:
    planner = MPCPlanner(MPCConfig(horizon=20, n_slots=2, rescue_solver="fatrop"))
    results, xs = run(planner, np.array([2.0, -75.0, math.pi / 2, 8.0]), crossing, 80)
    assert max(r.max_violation for r in results) <= TOL
    assert not any(r.used_fallback for r in results)
    assert crossing_clearance(xs, planner) > float(mahalanobis_radius(0.99)) * 0.1


def test_impossible_situation_falls_back_and_never_raises(rti) -> None:
    rti.reset()
    x0 = np.array([2.0, -40.0, math.pi / 2, 6.0])
    obs = static_disc(rti.config.horizon, centre=(2.0, -38.0), radius=3.0)  # on the car
    r = rti.solve(x0, obs, reference=PATH)
    assert r.used_fallback and not r.success
    assert r.status.startswith("fallback: violation")
    assert r.states.shape == (21, 4) and r.controls.shape == (20, 2)
    assert r.controls[0, 0] == pytest.approx(-5.0)  # hard braking
    assert np.all(np.diff(r.states[:, 3]) <= 1e-12) and r.states[-1, 3] == 0.0
    # and the loop keeps running on the next call
    r2 = rti.solve(step(x0, r.control, 0.1), obs, reference=PATH)
    assert r2.used_fallback


def test_solver_failure_falls_back() -> None:
    planner = MPCPlanner(MPCConfig(horizon=10, n_slots=1, solver="ipopt", max_iter=1))
    r = planner.solve(np.array([2.0, -60.0, math.pi / 2 + 0.3, 8.0]), None, reference=PATH)
    assert r.used_fallback and "Maximum_Iterations_Exceeded" in r.status


def test_more_ellipses_than_slots_are_reported(rti) -> None:
    rti.reset()
    preds = [constant_velocity_prediction((x, -30.0), (0.0, 0.0)) for x in (-6.0, -8.0, -10.0)]
    r = rti.solve(np.array([2.0, -60.0, math.pi / 2, 8.0]), preds, reference=PATH)
    assert r.n_obstacles == 3 and r.n_dropped == 1


def test_bad_inputs_raise_clear_errors_at_the_call(rti) -> None:
    # a non-finite state is a data fault, not a programming error: flagged fallback, no raise
    r = rti.solve(np.array([np.nan, 0.0, 0.0, 1.0]), None, reference=PATH)
    assert r.used_fallback and not r.success and r.status == "fallback: input: x0[0] is nan"
    assert np.all(np.isfinite(r.controls))
    with pytest.raises(InputError, match=r"x0 must have shape \(4\)"):
        rti.solve(np.zeros(5), None, reference=PATH)
    wrong = ObstacleArrays(np.zeros((1, 5, 2)), np.tile(np.eye(2), (1, 5, 1, 1)))
    with pytest.raises(InputError, match=r"shape \(M, 21, 2\) for horizon N = 20"):
        rti.solve(np.array([2.0, -60.0, math.pi / 2, 8.0]), wrong, reference=PATH)
    with pytest.raises(InputError, match="reference must be a ReferencePath"):
        rti.solve(np.array([2.0, -60.0, math.pi / 2, 8.0]), None, reference=[0, 1])


def test_solve_mutates_no_input_and_risk_allocation_is_used() -> None:
    planner = MPCPlanner(MPCConfig(horizon=15, n_slots=1, horizon_risk=0.01))
    x0 = np.array([2.0, -60.0, math.pi / 2, 8.0])
    pred = constant_velocity_prediction((-3.0, -45.0), (1.0, 0.0))
    before = (x0.copy(), pred.branches[0].means.copy())
    r = planner.solve(x0, [pred], reference=PATH)
    np.testing.assert_array_equal(x0, before[0])
    np.testing.assert_array_equal(pred.branches[0].means, before[1])
    assert np.sum(1 - r.confidences[1:]) <= 0.01
    assert r.success
    # per-call overrides, no rebuild
    r95 = planner.solve(x0, [pred], reference=PATH, confidence=0.95)
    np.testing.assert_allclose(r95.confidences, 0.95)
    r_tight = planner.solve(x0, [pred], reference=PATH, horizon_risk=0.001)
    assert np.sum(1 - r_tight.confidences[1:]) <= 0.001
    with pytest.raises(ParameterError, match="at most one"):
        planner.solve(x0, [pred], reference=PATH, confidence=0.9, horizon_risk=0.01)


def test_real_lqr_prediction_crossing_is_not_violated() -> None:
    from prediction import LQRPredictor, highway_intersection

    predictor = LQRPredictor(highway_intersection())
    planner = MPCPlanner(MPCConfig(horizon=20, n_slots=4))
    # a pedestrian on the south crosswalk (y = -13.25), walking east across the ego's lane
    ped = np.array([-5.0, -13.25, 1.3, 0.0])
    x = np.array([2.0, -50.0, math.pi / 2, 8.0])
    worst, fallbacks = 0.0, 0
    for _ in range(40):
        pred = predictor.predict(ped, horizon=30)
        r = planner.solve(x, [pred], reference=PATH)
        worst, fallbacks = max(worst, r.max_violation), fallbacks + r.used_fallback
        x = step(x, r.control, 0.1)
        ped = ped + np.array([1.3 * 0.1, 0.0, 0.0, 0.0])
    assert pred.n_branches >= 1
    assert worst <= TOL and fallbacks == 0


def test_stop_line_is_respected(rti) -> None:
    rti.reset()
    x = np.array([2.0, -70.0, math.pi / 2, 8.0])
    for _ in range(60):
        r = rti.solve(x, None, reference=PATH, stop_s=30.0)  # the line at y = -50 m
        x = step(x, r.control, 0.1)
        assert PATH.project(x[:2]) <= 30.0 + 0.05
    assert x[3] < 0.2 and PATH.project(x[:2]) > 25.0  # it drove up to the line


def test_sqp_converges_and_unknown_qp_solver_is_reported() -> None:
    planner = MPCPlanner(MPCConfig(horizon=10, n_slots=1, solver="sqp", max_iter=20))
    r = planner.solve(np.array([2.5, -60.0, math.pi / 2, 6.0]), None, reference=PATH)
    assert r.success and r.status == "converged" and r.iterations > 1
    with pytest.raises(ParameterError, match="qp_solver 'nope' cannot be loaded"):
        MPCPlanner(MPCConfig(horizon=5, n_slots=1, qp_solver="nope"))


def test_speed_limit_caps_the_plan_below_the_reference_speed(rti) -> None:
    rti.reset()
    x = np.array([2.0, -70.0, math.pi / 2, 4.0])
    xs = [x]
    for _ in range(60):
        r = rti.solve(x, None, reference=PATH, speed_limit=6.0)
        assert r.success and np.max(r.states[1:, 3]) <= 6.0 + 1e-6
        x = step(x, r.control, rti.config.dt)
        xs.append(x)
    assert abs(xs[-1][3] - 6.0) < 0.05  # it drives at the limit, not at the 8 m/s reference
    # a car above the limit is planned down to it, braking at most 0.9 of the maximum
    r = rti.solve(np.array([2.0, -70.0, math.pi / 2, 9.0]), None, reference=PATH, speed_limit=6.0)
    v = r.states[:, 3]
    k = np.arange(len(v))
    envelope = np.maximum(6.0, 9.0 - 0.9 * rti.config.vehicle.brake_max * rti.config.dt * k)
    assert np.all(v[1:] <= envelope[1:] + 1e-6) and 5.5 < v[-1] <= 6.0 + 1e-6
    with pytest.raises(ParameterError, match="speed_limit"):
        rti.solve(x, None, reference=PATH, speed_limit=-1.0)


def test_rescue_solve_gets_the_obstacle_radii(monkeypatch) -> None:
    planner = MPCPlanner(MPCConfig(horizon=10, n_slots=1, rescue_solver="ipopt"))
    real_attempt = planner._attempt
    monkeypatch.setattr(planner, "_attempt", lambda *a: replace(real_attempt(*a), ok=False, status="forced"))
    seen = {}
    real_rescue = planner._rescue.solve

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real_rescue(*args, **kwargs)

    monkeypatch.setattr(planner._rescue, "solve", spy)
    pred = constant_velocity_prediction((-4.0, -50.0), (1.3, 0.0), horizon=10)
    r = planner.solve(np.array([2.0, -70.0, math.pi / 2, 8.0]), [pred], reference=PATH, obstacle_radii=[0.3])
    assert seen["obstacle_radii"] == [0.3] and r.status.startswith("rescued")
