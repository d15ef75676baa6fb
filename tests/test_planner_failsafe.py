"""The fail-safe planner: a lower far-horizon level, guarded by a full-level braking check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import FailSafePlanner, MPCConfig, MPCPlanner, step, straight_path
from prediction.errors import InputError, ParameterError
from tests.synthetic_predictions import constant_velocity_prediction

PATH = straight_path((2.0, -80.0), math.pi / 2, 200.0, speed=8.0)
TOL = MPCConfig().violation_tolerance
CFG = MPCConfig(horizon=20, n_slots=2, far_confidence=0.6, near_horizon=1.0)


def drive(planner, x, obstacles_at, steps):
    out, xs = [], [x]
    for k in range(steps):
        obs = obstacles_at(k)
        r = planner.solve(x, obs, reference=PATH)
        out.append((r, obs))
        x = step(x, r.control, planner.config.dt)
        xs.append(x)
    return out, np.array(xs)


def test_far_confidence_profile_and_validation() -> None:
    levels = CFG.step_levels()
    assert levels.shape == (21,)
    assert np.all(levels[:11] == 0.99) and np.all(levels[11:] == 0.6)
    with pytest.raises(ParameterError, match="far_confidence"):
        MPCConfig(far_confidence=0.995)  # above confidence
    with pytest.raises(ParameterError, match="horizon_risk"):
        MPCConfig(far_confidence=0.9, horizon_risk=0.1)
    with pytest.raises(ParameterError, match="above 0.5"):
        MPCConfig(far_confidence=0.4)  # the half-plane form needs > 0.5
    with pytest.raises(ParameterError, match="far_confidence"):
        FailSafePlanner(MPCConfig(horizon=10))
    assert MPCPlanner(CFG).confidences[-1] == 0.6


def test_accepted_plans_keep_a_full_level_braking_path_and_rejections_use_the_safe_plan() -> None:
    """A pedestrian standing 3.5 m beside the lane, re-predicted with fast-growing uncertainty:
    its full-level ellipses close the lane after about 2 s, its far-level ones never do. The
    nominal plan drives on; it must be rejected before braking can no longer stop the car
    clear of the full-level ellipses, and every accepted plan must pass the check."""
    planner = FailSafePlanner(CFG)

    def ped(k):
        return [constant_velocity_prediction((-1.5, -45.0), (0.0, 0.0), horizon=30, sigma_rate=0.5)]

    out, xs = drive(planner, np.array([2.0, -75.0, math.pi / 2, 8.0]), ped, 60)
    statuses = [r.status for r, _ in out]
    assert any(s.startswith("fail-safe ok") for s in statuses)
    assert any(s.startswith("fail-safe rejected") for s in statuses)
    assert planner.n_rejected == sum(s.startswith("fail-safe rejected") for s in statuses)
    for r, obs in out:
        assert r.max_violation <= TOL or r.used_fallback
        if r.status.startswith("fail-safe ok"):
            assert planner.braking_violation(r, obs) <= TOL
            assert np.all(r.confidences[11:] == 0.6)
        else:
            assert np.all(r.confidences == 0.99)


def test_crossing_pedestrian_is_passed_without_violation() -> None:
    planner = FailSafePlanner(CFG)

    def crossing(k):
        pos = np.array([-4.0, -45.0]) + np.array([1.3, 0.0]) * 0.1 * k
        return [constant_velocity_prediction(tuple(pos), (1.3, 0.0), horizon=30)]

    out, xs = drive(planner, np.array([2.0, -75.0, math.pi / 2, 8.0]), crossing, 80)
    assert all(r.max_violation <= TOL for r, _ in out if not r.used_fallback)
    # the optimistic nominal plan may end in the braking fallback, but only briefly
    assert sum(r.used_fallback for r, _ in out) <= 5
    peds = np.array([-4.0, -45.0]) + np.array([1.3, 0.0]) * 0.1 * np.arange(len(xs))[:, None]
    from planner.vehicle import disc_centers

    d = disc_centers(xs, planner.disc_offsets) - peds[:, None]
    assert float(np.min(np.hypot(d[..., 0], d[..., 1])) - planner.disc_radius) > 0.2
    assert xs[-1, 1] > -40.0


def test_reset_and_bad_state() -> None:
    planner = FailSafePlanner(CFG)
    planner.n_rejected = 3
    planner.reset()
    assert planner.n_rejected == 0
    plan = planner.solve(np.array([0.0, np.nan, 0.0, 1.0]), None, reference=PATH)
    assert plan.used_fallback and not plan.success and "input: x0[1] is nan" in plan.status
    assert np.isfinite(plan.controls).all()
    with pytest.raises(InputError, match="x0"):
        planner.solve(np.zeros(3), None, reference=PATH)
