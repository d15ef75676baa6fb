"""One solver run from a guess and the check of its plan."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.checks import PlanCheck


@dataclass(frozen=True)
class Attempt:
    """One solver run from a guess and the check of its plan.

    Attributes
    ----------
    w : ndarray
        Decision variables of the solution.
    ok : bool
        The solver reported success.
    status : str
        The solver's status (prefixed by the policy for restarts and rescues).
    iterations : int
        SQP iterations (QP solves) or interior-point iterations.
    plan : PlanCheck
        The checked plan (the model's rollout of the clipped inputs).
    n_dropped : int
        Most tracks left out of the slots at one step.
    """

    w: np.ndarray
    ok: bool
    status: str
    iterations: int
    plan: PlanCheck
    n_dropped: int

    @property
    def states(self) -> np.ndarray:
        """Planned states ``(N+1, 4)``."""
        return self.plan.states

    def accepted(self, tolerance: float) -> bool:
        """The plan may be used: solved, finite and within every tolerance."""
        return self.ok and self.plan.finite and self.plan.within(tolerance)

    def reason(self, tolerance: float) -> str:
        """Why the plan is not accepted (empty when it is; for the fallback's status)."""
        if not self.ok:
            return self.status
        if not self.plan.finite:
            return "non-finite plan"
        parts = []
        if self.plan.violation > tolerance:
            parts.append(f"violation {self.plan.violation:.3g} > tolerance {tolerance:.3g}")
        if self.plan.faults:
            parts.append("infeasible: " + "; ".join(self.plan.faults))
        return "; ".join(parts)
