"""``MPCPlanner.solve`` reports success only for a plan that satisfies its constraints.

A plan that leaves its corridor, cannot stop before its stop line or starts from a car facing
against the path, and any call with a non-finite input, gives the flagged braking fallback
(``used_fallback``) with a status saying why, never a silent success and never an exception;
bad configuration values are rejected when the config is built.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import FailSafePlanner, MPCConfig, MPCPlanner, straight_path
from prediction.errors import ParameterError
from tests.synthetic_predictions import constant_velocity_prediction

PATH = straight_path((2.0, -80.0), math.pi / 2, 200.0, speed=8.0)
ON_LANE = np.array([2.0, -60.0, math.pi / 2, 8.0])


@pytest.fixture(scope="module")
def planner() -> MPCPlanner:
    return MPCPlanner(MPCConfig(horizon=15, n_slots=2))


def assert_flagged_fallback(r, fragment: str) -> None:
    assert not r.success and r.used_fallback
    assert r.status.startswith("fallback: ") and fragment in r.status
    assert np.all(np.isfinite(r.controls)) and r.controls.shape == (15, 2)
    assert r.controls[0, 0] < 0.0 or r.states[0, 3] == 0.0  # brakes (or already stands)


def test_a_valid_call_still_succeeds(planner) -> None:
    planner.reset()
    r = planner.solve(ON_LANE, None, reference=PATH)
    assert r.success and not r.used_fallback and not r.status.startswith("fallback")
    assert r.corridor_violation <= planner.config.violation_tolerance
    assert r.max_violation == 0.0 and np.all(np.isfinite(r.states))


def test_car_700_m_off_its_path_is_not_a_success(planner) -> None:
    planner.reset()
    r = planner.solve(np.array([702.0, -60.0, math.pi / 2, 8.0]), None, reference=PATH)
    assert_flagged_fallback(r, "infeasible: corridor violation ")
    tol = planner.config.corridor_tolerance
    assert f"m > tol {tol:g} m" in r.status
    assert r.corridor_violation > 600.0  # the braking plan is as far off: reported, not hidden


@pytest.mark.parametrize("speed", [0.0, 8.0])
def test_facing_backwards_is_not_a_silent_success(planner, speed) -> None:
    planner.reset()
    x0 = np.array([2.0, -60.0, -math.pi / 2, speed])
    r = planner.solve(x0, None, reference=PATH)
    assert_flagged_fallback(
        r, "x0 faces against the reference (heading error 3.14 rad > max_heading_error 1.57 rad)"
    )
    assert np.max(r.states[:, 3]) <= speed + 1e-9  # it does not plan to speed up backwards


def test_stop_line_behind_the_car_is_not_a_success(planner) -> None:
    planner.reset()
    s_now = float(PATH.project(ON_LANE[:2]))
    r = planner.solve(ON_LANE, None, reference=PATH, stop_s=s_now - 5.0)
    assert_flagged_fallback(r, "infeasible: stop-line violation ")


def test_stop_s_nan_is_a_flagged_fallback_not_a_casadi_error(planner) -> None:
    planner.reset()
    r = planner.solve(ON_LANE, None, reference=PATH, stop_s=math.nan)
    assert_flagged_fallback(r, "input: stop_s is nan")
    assert r.status == "fallback: input: stop_s is nan"
    # the loop goes on: the next call with valid inputs plans again
    assert planner.solve(ON_LANE, None, reference=PATH).success


def _prediction(nan: bool = False) -> list:
    """One pedestrian crossing ahead (a NaN in its predicted means with ``nan``)."""
    pred = constant_velocity_prediction((-4.0, -45.0), (1.3, 0.0), horizon=15)
    if nan:
        pred.branches[0].means[3, 0] = math.nan
    return [pred]


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"x0": np.array([2.0, math.inf, math.pi / 2, 8.0])}, "input: x0[1] is inf"),
        ({"x0": np.array([2.0, -60.0, math.pi / 2, math.nan])}, "input: x0[3] is nan"),
        ({"u_prev": np.array([math.nan, 0.0])}, "input: u_prev[0] is nan"),
        ({"time_offset": math.nan}, "input: time_offset is nan"),
        ({"speed_limit": math.inf}, "input: speed_limit is inf"),
        ({"stop_s": -math.inf}, "input: stop_s is -inf"),
        (
            {"obstacles": _prediction(nan=True), "obstacle_radii": [0.3]},
            "input: obstacles[0] branch 0 has non-finite means or covariances",
        ),
        (
            {"obstacles": _prediction(), "obstacle_radii": [math.nan]},
            "input: obstacle_radii hold non-finite values",
        ),
    ],
)
def test_non_finite_inputs_are_flagged_fallbacks_naming_the_input(planner, kwargs, fragment) -> None:
    planner.reset()
    planner.solve(ON_LANE, None, reference=PATH)  # a last plan exists
    kw = dict(kwargs)
    x0, obstacles = kw.pop("x0", ON_LANE), kw.pop("obstacles", None)
    r = planner.solve(x0, obstacles, reference=PATH, **kw)
    assert_flagged_fallback(r, fragment)
    assert math.isnan(r.max_violation)  # not evaluated on a non-finite input


def test_failsafe_planner_passes_the_flagged_fallback_on() -> None:
    fs = FailSafePlanner(MPCConfig(horizon=15, n_slots=2, far_confidence=0.9))
    r = fs.solve(ON_LANE, None, reference=PATH, stop_s=math.nan)
    assert r.used_fallback and not r.success and "input: stop_s is nan" in r.status


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"corridor_tolerance": math.nan}, "corridor_tolerance must be finite"),
        ({"corridor_tolerance": -1.0}, "corridor_tolerance must be finite and in"),
        ({"max_heading_error": 4.0}, r"max_heading_error must be finite and in \(0, 3.14159"),
        ({"violation_tolerance": math.inf}, "violation_tolerance must be finite"),
        ({"horizon": True}, "horizon must be an integer"),
        ({"n_slots": 2.0}, "n_slots must be an integer"),
        ({"confidence": "0.9"}, r"confidence must be a real number, got '0.9' \(str\)"),
        ({"dt": math.nan}, "dt must be finite"),
        ({"verbose": "yes"}, "verbose must be True or False"),
        ({"qp_solver": 3}, "qp_solver must be a CasADi conic plugin name"),
    ],
)
def test_bad_config_values_are_rejected_at_construction(kwargs, match) -> None:
    with pytest.raises(ParameterError, match=match):
        MPCConfig(**kwargs)
