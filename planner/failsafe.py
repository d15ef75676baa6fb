"""Fail-safe planning: an optimistic nominal plan, accepted only with a safe way to stop.

:class:`FailSafePlanner` runs two :class:`~planner.MPCPlanner` instances built from one
:class:`~planner.MPCConfig` that sets ``far_confidence``:

- the *nominal* planner keeps ``confidence`` on the first ``near_horizon`` seconds and the lower
  ``far_confidence`` beyond (the far part of a plan is replanned ten times a second and only
  shapes where the car intends to go);
- its plan is accepted only if **braking as hard as allowed (``brake_max``) right after its
  first step**, along the plan's own path (the braking fallback's manoeuvre), keeps every disc
  out of every ellipse at the full ``confidence`` at every step ``1..N`` (the fail-safe
  check);
- otherwise the *safe* planner (``confidence`` at every step: :class:`MPCPlanner`'s default
  behaviour) plans this step, and its own fallback applies when it fails.

So the input applied always comes either with a full-level braking continuation checked
explicitly or from the full-level plan itself. This is the fail-safe idea of Magdici and
Althoff (ITSC 2016) and of contingency MPC (Alsterda, Brown and Gerdes, 2019), reduced to a
check of the one contingency that matters most (an emergency stop) instead of a second
trajectory in the optimisation problem.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from planner.config import MPCConfig
from planner.fallback import braking_plan
from planner.mpc import MPCPlanner, PlanResult
from planner.reference import ReferencePath
from prediction.errors import ParameterError
from prediction.validation import check_shape


class FailSafePlanner:
    """Nominal plan at a lower far-horizon level, guarded by a full-level braking check.

    Parameters
    ----------
    config : MPCConfig
        Must set ``far_confidence``; ``confidence`` is the level the braking check and the
        safe planner keep at every step.

    Attributes
    ----------
    nominal, safe : MPCPlanner
    n_rejected : int
        Steps since :meth:`reset` whose nominal plan failed the check (the safe plan was used).
    """

    def __init__(self, config: MPCConfig) -> None:
        if config.far_confidence is None:
            raise ParameterError(
                "FailSafePlanner needs MPCConfig.far_confidence (the nominal "
                "plan's level beyond near_horizon)"
            )
        self.config = config
        self.nominal = MPCPlanner(config)
        self.safe = MPCPlanner(replace(config, far_confidence=None))
        self.reset()

    @property
    def disc_offsets(self) -> np.ndarray:
        """Longitudinal offsets [m] of the ego discs from the body centre."""
        return self.nominal.disc_offsets

    @property
    def disc_radius(self) -> float:
        """Radius [m] of each ego disc."""
        return self.nominal.disc_radius

    def reset(self) -> None:
        """Forget both planners' warm starts and the rejection count."""
        self.nominal.reset()
        self.safe.reset()
        self._last_u = np.zeros(2)
        self._safe_in_use = False
        self.n_rejected = 0

    def braking_violation(
        self,
        plan: PlanResult,
        obstacles: object,
        *,
        time_offset: float = 0.0,
        obstacle_radii: Sequence[float] | np.ndarray | None = None,
    ) -> float:
        """Largest entry ``1 - (p - c)^T E (p - c)`` into the full-level ellipses (steps
        ``1..N``) of braking hard from the plan's step 1 along its path (0: none entered).

        Parameters
        ----------
        plan : PlanResult
            A plan from :meth:`MPCPlanner.solve` at the current state.
        obstacles, time_offset, obstacle_radii
            As given to :meth:`MPCPlanner.solve`.
        """
        c = self.config
        N = c.horizon
        states, controls = plan.states, plan.controls
        stop, _ = braking_plan(
            states[1],
            N - 1,
            c.dt,
            c.vehicle,
            last_states=states[1:],
            last_controls=controls[1:],
            steer_prev=float(controls[0, 1]),
        )
        path = np.vstack([states[:1], stop])  # step k of the continuation is at time k dt
        tracks = self.safe.obstacle_tracks(obstacles, time_offset=time_offset, obstacle_radii=obstacle_radii)
        return self.safe.max_violation(path, tracks)

    def solve(
        self,
        x0: np.ndarray,
        obstacles: object = None,
        *,
        reference: ReferencePath,
        u_prev: np.ndarray | None = None,
        stop_s: float | None = None,
        time_offset: float = 0.0,
        speed_limit: float | None = None,
        obstacle_radii: Sequence[float] | np.ndarray | None = None,
    ) -> PlanResult:
        """Plan one step (same arguments and result as :meth:`MPCPlanner.solve`, without the
        per-call level overrides). ``status`` says which plan was used:
        ``"fail-safe ok: ..."`` (the nominal plan passed the check) or
        ``"fail-safe rejected (braking violation v): ..."`` (the safe planner's plan)."""
        # shapes are programming errors; non-finite values give the nominal planner's flagged
        # braking fallback (a closed loop is never crashed by one bad measurement)
        x0 = check_shape("x0", np.asarray(x0, dtype=float), (4,))
        u_last = (
            self._last_u if u_prev is None else check_shape("u_prev", np.asarray(u_prev, dtype=float), (2,))
        )
        kw: dict[str, Any] = {
            "reference": reference,
            "u_prev": u_last,
            "stop_s": stop_s,
            "time_offset": time_offset,
            "speed_limit": speed_limit,
            "obstacle_radii": obstacle_radii,
        }
        nominal = self.nominal.solve(x0, obstacles, **kw)
        if not nominal.used_fallback:
            viol = self.braking_violation(
                nominal, obstacles, time_offset=time_offset, obstacle_radii=obstacle_radii
            )
            if viol <= self.config.violation_tolerance:
                if self._safe_in_use:  # its warm start is stale from now on
                    self.safe.reset()
                    self._safe_in_use = False
                self._last_u = nominal.controls[0].copy()
                return replace(nominal, status=f"fail-safe ok: {nominal.status}")
            reason = f"braking violation {viol:.3g}"
        else:
            reason = "nominal fallback"
        self.n_rejected += 1
        self._safe_in_use = True
        safe = self.safe.solve(x0, obstacles, **kw)
        self._last_u = safe.controls[0].copy()
        return replace(
            safe,
            status=f"fail-safe rejected ({reason}): {safe.status}",
            solve_time_s=safe.solve_time_s + nominal.solve_time_s,
            iterations=safe.iterations + nominal.iterations,
        )
