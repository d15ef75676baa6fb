"""Planner vehicle model and configuration: numpy vs CasADi, disc cover, parameter errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import CostWeights, MPCConfig, VehicleParams, casadi_step, rollout, step
from planner.vehicle import disc_centers
from prediction.errors import InputError, ParameterError

F = casadi_step(0.1)


@settings(max_examples=60, deadline=None)
@given(
    psi=st.floats(-math.pi, math.pi),
    v=st.floats(0.0, 15.0),
    a=st.floats(-5.0, 3.0),
    delta=st.floats(-0.7, 0.7),
)
def test_numpy_and_casadi_models_agree(psi: float, v: float, a: float, delta: float) -> None:
    x = np.array([1.0, -2.0, psi, v])
    u = np.array([a, delta])
    np.testing.assert_allclose(step(x, u, 0.1), np.asarray(F(x, u)).ravel(), atol=1e-12)


def test_bicycle_closed_forms() -> None:
    # straight line at constant speed; constant acceleration integrates exactly
    x = step(np.array([0.0, 0.0, 0.0, 10.0]), np.array([2.0, 0.0]), 0.1)
    np.testing.assert_allclose(x, [1.0 + 0.01, 0.0, 0.0, 10.2], atol=1e-12)
    # steady turn: yaw rate v sin(beta) / lr with beta = atan(tan(delta) / 2)
    delta, v = 0.3, 5.0
    xs = rollout(np.array([0.0, 0.0, 0.0, v]), np.tile([0.0, delta], (10, 1)), 0.1)
    beta = math.atan(math.tan(delta) / 2)
    assert xs[-1, 2] == pytest.approx(v * math.sin(beta) / 2.5 * 1.0, rel=1e-9)


def test_discs_cover_the_body() -> None:
    vp = VehicleParams()
    for n in (1, 2, 3):
        offsets, r = vp.disc_offsets(n), vp.disc_radius(n)
        gx, gy = np.meshgrid(np.linspace(-2.5, 2.5, 21), np.linspace(-1.0, 1.0, 9))
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        centres = disc_centers(np.array([[0.0, 0.0, 0.0, 0.0]]), offsets)[0]
        d = np.min(np.hypot(*(pts[:, None] - centres[None]).transpose(2, 0, 1)), axis=1)
        assert np.all(d <= r + 1e-9)
    assert vp.disc_radius(3) < vp.disc_radius(2) < vp.disc_radius(1)


def test_bad_parameters_are_reported() -> None:
    with pytest.raises(ParameterError, match="steer_max"):
        VehicleParams(steer_max=2.0)
    with pytest.raises(ParameterError, match="brake_max"):
        VehicleParams(brake_max=-1.0)
    with pytest.raises(ParameterError, match="solver must be one of"):
        MPCConfig(solver="snopt")
    with pytest.raises(ParameterError, match="horizon"):
        MPCConfig(horizon=1)
    with pytest.raises(ParameterError, match="horizon_risk"):
        MPCConfig(horizon_risk=1.5)
    with pytest.raises(ParameterError, match="terminal_brake"):
        MPCConfig(terminal_brake=9.0)
    with pytest.raises(ParameterError, match="CostWeights.speed"):
        CostWeights(speed=-1.0)
    with pytest.raises(InputError, match=r"x must have shape \(4\), got \(3,\)"):
        step(np.zeros(3), np.zeros(2), 0.1)
