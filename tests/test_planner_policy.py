"""The retry policy on hand-made attempts: cold restarts, standstill restarts, the rescue."""

from __future__ import annotations

import numpy as np

from planner.attempt import Attempt
from planner.checks import PlanCheck
from planner.policy import STALL_SPEED, Decision, RetryPolicy

TOL = 0.05


def attempt(
    status: str,
    *,
    ok: bool = True,
    violation: float = 0.0,
    end_speed: float = 8.0,
    faults: tuple[str, ...] = (),
    iterations: int = 1,
) -> Attempt:
    states = np.zeros((4, 4))
    states[-1, 3] = end_speed
    plan = PlanCheck(states, np.zeros((3, 2)), True, violation, 0.0, faults)
    return Attempt(np.zeros(3), ok, status, iterations, plan, 0)


def decide(
    first: Attempt,
    cold: Attempt,
    *,
    warm: bool = True,
    start_speed: float = 8.0,
    rescue=None,
    cold_restarts: bool = True,
) -> tuple[Decision, list[str]]:
    runs: list[str] = []

    def run(a: Attempt):
        def call() -> Attempt:
            runs.append(a.status)
            return a

        return call

    policy = RetryPolicy(TOL, cold_restarts=cold_restarts)
    return policy.decide(
        run(first), run(cold), warm=warm, start_speed=start_speed, reference_speed=8.0, rescue=rescue
    ), runs


def test_an_accepted_warm_plan_is_kept_without_restart() -> None:
    d, runs = decide(attempt("warm"), attempt("cold"))
    assert d.accepted and d.attempt.status == "warm" and runs == ["warm"] and d.reason == ""


def test_a_failed_warm_plan_is_restarted_cold() -> None:
    d, runs = decide(attempt("warm", violation=0.3, iterations=3), attempt("cold", iterations=2))
    assert runs == ["warm", "cold"] and d.accepted and d.iterations == 5
    assert d.attempt.status == "cold restart: cold"


def test_a_failed_cold_restart_keeps_the_warm_plan_and_its_reason() -> None:
    d, _ = decide(attempt("warm", violation=0.3), attempt("cold", ok=False))
    assert not d.accepted and d.attempt.status == "warm"
    assert d.reason == f"violation 0.3 > tolerance {TOL:.3g}"


def test_no_cold_restart_without_a_warm_start_or_for_other_solvers() -> None:
    for kw in ({"warm": False}, {"cold_restarts": False}):
        d, runs = decide(attempt("first", faults=("corridor violation",)), attempt("cold"), **kw)
        assert runs == ["first"] and not d.accepted
        assert d.reason == "infeasible: corridor violation"


def test_a_standstill_is_restarted_and_the_faster_plan_kept() -> None:
    slow = STALL_SPEED / 2
    d, runs = decide(attempt("warm", end_speed=slow), attempt("cold", end_speed=2.0), start_speed=0.0)
    assert runs == ["warm", "cold"] and d.attempt.status == "standstill restart: cold"
    d, _ = decide(attempt("warm", end_speed=slow), attempt("cold", end_speed=slow + 0.1), start_speed=0.0)
    assert d.attempt.status == "warm"  # not faster by STALL_SPEED: the warm plan stays
    _, runs = decide(attempt("warm", end_speed=slow), attempt("cold"), start_speed=3.0)
    assert runs == ["warm"]  # a moving car is no standstill


def test_the_rescue_runs_only_for_a_plan_still_not_accepted() -> None:
    calls = []

    def rescue(best: Attempt) -> tuple[Attempt, int]:
        calls.append(best.status)
        return attempt("rescued"), 7

    d, _ = decide(attempt("warm", ok=False), attempt("cold", ok=False), rescue=rescue)
    assert calls == ["warm"] and d.accepted and d.attempt.status == "rescued"
    assert d.iterations == 1 + 1 + 7
    d, _ = decide(attempt("warm"), attempt("cold"), rescue=rescue)
    assert calls == ["warm"] and d.attempt.status == "warm"


def test_a_refused_step_has_no_attempt() -> None:
    d = Decision.refused("infeasible: facing backwards")
    assert d.attempt is None and not d.accepted and d.iterations == 0
