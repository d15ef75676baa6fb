"""What a step does when a plan is not accepted.

:class:`RetryPolicy` restarts RTI from a cold guess (also when a warm-started plan stands
still while the path is free), then asks the rescue solver, and otherwise leaves the step to
the braking fallback (:meth:`planner.MPCPlanner.solve`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from planner.attempt import Attempt

#: A plan ending below this speed [m/s] from a standing start is retried cold.
STALL_SPEED = 0.5


@dataclass(frozen=True)
class Decision:
    """The plan chosen for a step.

    Attributes
    ----------
    attempt : Attempt or None
        The best run (None when nothing was solved).
    iterations : int
        Iterations of every run of the step.
    accepted : bool
        ``attempt`` may be used; otherwise the braking fallback is.
    reason : str
        Why it is not accepted (empty when it is).
    """

    attempt: Attempt | None
    iterations: int
    accepted: bool
    reason: str

    @classmethod
    def refused(cls, reason: str) -> Decision:
        """No run at all: the step goes to the fallback for ``reason``."""
        return cls(None, 0, False, reason)


@dataclass(frozen=True)
class RetryPolicy:
    """Which solver runs a step gets, and which plan it keeps.

    Attributes
    ----------
    tolerance : float
        ``MPCConfig.violation_tolerance``.
    cold_restarts : bool
        Restart a warm-started run from a cold guess when its plan is not accepted or stands
        still (RTI: an iterate stays near its warm start's local minimum).
    stall_speed : float
        [m/s], see :data:`STALL_SPEED`.
    """

    tolerance: float
    cold_restarts: bool
    stall_speed: float = STALL_SPEED

    def decide(
        self,
        first: Callable[[], Attempt],
        cold: Callable[[], Attempt],
        *,
        warm: bool,
        start_speed: float,
        reference_speed: float,
        rescue: Callable[[Attempt], tuple[Attempt, int]] | None = None,
    ) -> Decision:
        """Run ``first`` (from the warm start, or a cold guess when ``warm`` is False), then
        the restarts and the rescue as needed.

        Parameters
        ----------
        first, cold : callable
            Solver runs from the initial guess and from a cold guess.
        warm : bool
            ``first`` starts from a warm start.
        start_speed, reference_speed : float
            Current speed and the path's reference speed [m/s] (the standstill test).
        rescue : callable, optional
            ``best -> (attempt, iterations)``: another solver for a plan that is still not
            accepted (``best`` itself when it fails too).
        """
        best = first()
        iterations = best.iterations
        if self.cold_restarts and warm:
            best, n = self._restarted(best, cold, start_speed, reference_speed)
            iterations += n
        if not best.accepted(self.tolerance) and rescue is not None:
            best, n = rescue(best)
            iterations += n
        return Decision(best, iterations, best.accepted(self.tolerance), best.reason(self.tolerance))

    def _restarted(
        self, best: Attempt, cold: Callable[[], Attempt], start_speed: float, reference_speed: float
    ) -> tuple[Attempt, int]:
        """A cold restart when ``best`` is not accepted (the warm start may hold the iterate
        in a bad local minimum), or when it keeps a standing car standing though the path
        moves on (an RTI iterate can stay at that KKT point after the way has cleared: the
        cold plan is kept when it is accepted and ends faster)."""
        if not best.accepted(self.tolerance):
            restart = cold()
            if restart.accepted(self.tolerance):
                return replace(restart, status=f"cold restart: {restart.status}"), restart.iterations
            return best, restart.iterations
        if not self._stalled(best, start_speed, reference_speed):
            return best, 0
        restart = cold()
        if restart.accepted(self.tolerance) and restart.states[-1, 3] > best.states[-1, 3] + self.stall_speed:
            return replace(restart, status=f"standstill restart: {restart.status}"), restart.iterations
        return best, restart.iterations

    def _stalled(self, best: Attempt, start_speed: float, reference_speed: float) -> bool:
        """The car stands and its plan keeps it (nearly) standing though the reference moves."""
        return bool(
            start_speed < self.stall_speed
            and best.states[-1, 3] < self.stall_speed
            and reference_speed > 2 * self.stall_speed
        )
