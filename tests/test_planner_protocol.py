"""The ``Planner`` protocol: what a closed loop needs, satisfied by both planners."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from planner import FailSafePlanner, MPCConfig, MPCPlanner, Planner, PlanResult, straight_path

SMALL = {"horizon": 10, "n_slots": 1, "n_discs": 2, "codegen": False}
PATH = straight_path((2.0, -80.0), math.pi / 2, 200.0, speed=8.0)


@pytest.fixture(scope="module")
def planners() -> dict[str, Planner]:
    return {
        "mpc": MPCPlanner(MPCConfig(**SMALL)),
        "failsafe": FailSafePlanner(MPCConfig(far_confidence=0.9, **SMALL)),
    }


def test_both_planners_are_planners(planners) -> None:
    for name, planner in planners.items():
        assert isinstance(planner, Planner), name
    assert not isinstance(object(), Planner)


@pytest.mark.parametrize("name", ["mpc", "failsafe"])
def test_solve_accepts_every_protocol_argument(planners, name) -> None:
    """Every parameter of ``Planner.solve`` exists in the implementation, of the same kind and
    with the same default (extra keyword-only parameters are allowed)."""
    expected = inspect.signature(Planner.solve).parameters
    actual = inspect.signature(type(planners[name]).solve).parameters
    for pname, param in expected.items():
        assert pname in actual, f"{name}.solve lacks {pname}"
        assert actual[pname].kind == param.kind, pname
        assert actual[pname].default == param.default, pname
    extra = [p for p in actual.values() if p.name not in expected]
    assert all(p.kind is p.KEYWORD_ONLY and p.default is not p.empty for p in extra)


@pytest.mark.parametrize("name", ["mpc", "failsafe"])
def test_a_protocol_call_plans(planners, name) -> None:
    planner: Planner = planners[name]
    planner.reset()
    x0 = np.array([2.0, -70.0, math.pi / 2, 8.0])
    result = planner.solve(
        x0,
        None,
        reference=PATH,
        u_prev=np.zeros(2),
        stop_s=None,
        time_offset=0.0,
        speed_limit=None,
        obstacle_radii=None,
    )
    assert isinstance(result, PlanResult) and result.success
    assert result.states.shape == (planner.config.horizon + 1, 4)
    assert planner.disc_offsets.shape == (planner.config.n_discs,) and planner.disc_radius > 0
